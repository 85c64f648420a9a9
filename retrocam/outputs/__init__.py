"""Where results go: the ``Output`` interface, its kinds, and the thread each runs on."""

from .base import Output, OutputConfig, OutputQueueConfig
from .registry import build_outputs, output_kinds, parse_outputs

__all__ = [
    "Output",
    "OutputConfig",
    "OutputQueueConfig",
    "build_outputs",
    "output_kinds",
    "parse_outputs",
]
