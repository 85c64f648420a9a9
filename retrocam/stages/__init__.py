"""Stages: ordered steps each camera's fused results pass through before the outputs."""

from .base import Stage
from .registry import StageConfig, build_stages, parse_stages, stage_kinds

__all__ = ["Stage", "StageConfig", "build_stages", "parse_stages", "stage_kinds"]
