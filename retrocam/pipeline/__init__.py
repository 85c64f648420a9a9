"""From frame pairs to the outputs: lanes, parallel detection and fusion, delivery per camera."""

from .lanes import LaneQueues, LaneStats, Policy
from .pipeline import OutputSpec, Pipeline, PipelineConfig, ProcessingCounters
from .processor import IrGate, LitIrPolicy, PairProcessor, lit_ir_gate

__all__ = [
    "IrGate",
    "LaneQueues",
    "LaneStats",
    "LitIrPolicy",
    "OutputSpec",
    "PairProcessor",
    "Pipeline",
    "PipelineConfig",
    "Policy",
    "ProcessingCounters",
    "lit_ir_gate",
]
