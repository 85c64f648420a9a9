"""The acquisition daemon: camera runners, control on each camera's thread, statistics."""

from .camera_runner import Backoff, CameraRunner
from .daemon import STOP_BUDGET_S, Daemon
from .statistics import CameraStatistics

__all__ = ["STOP_BUDGET_S", "Backoff", "CameraRunner", "CameraStatistics", "Daemon"]
