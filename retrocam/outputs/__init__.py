"""Where results go: stdout, JSON-lines files (and, later, transports and recorders)."""

from .base import Output, OutputConfig, build_outputs, parse_outputs

__all__ = ["Output", "OutputConfig", "build_outputs", "parse_outputs"]
