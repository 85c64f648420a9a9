"""Where results go: the output contract on stdout or in JSON-lines files, or text lines."""

from .base import Output, OutputConfig, build_outputs, parse_outputs

__all__ = ["Output", "OutputConfig", "build_outputs", "parse_outputs"]
