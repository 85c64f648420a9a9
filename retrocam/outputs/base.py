"""The ``Output`` interface: where results go.

An output receives every result of every camera, in sequence order per camera,
always from one thread: its own (see ``worker.py``), so a slow output holds up
nothing but itself. ``write`` is the one method an output must implement; the
others have do-nothing defaults. An output that publishes the daemon's status
sets ``takes_status`` and implements ``write_status``; one that offers remote
control (a transport such as Zenoh) implements ``serve``.

Robot-frame results (``robot/result.py``: one pose per marker in the output
frame, fused across cameras) reach an output that sets ``takes_robot``,
through ``write_robot``, on the same thread and behind the same queue as the
pair results. An output that publishes frames (TF) gets the static frame tree
once, before its thread starts, through ``attach_frames``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Literal

from ..schema import check, in_range

if TYPE_CHECKING:
    from ..control import Control
    from ..result import PairResult
    from ..robot.frames import FrameTree
    from ..robot.result import RobotResult

QueuePolicy = Literal["drop_oldest", "block"]


class Output(ABC):
    """Receives results from its own thread; see the module docstring."""

    #: Shown in logs and status; outputs that can appear twice make it unique (``jsonl:FILE``).
    name: str = "output"
    #: True when ``write_status`` does something (the daemon sends status snapshots then).
    takes_status: ClassVar[bool] = False
    #: True when ``write_robot`` does something (robot-frame results are queued for it then).
    takes_robot: ClassVar[bool] = False
    #: True when the output uses the colour image's colours (it records or shows it). When
    #: no output does, a replayed camera with ``color_decode: auto`` decodes colour to
    #: grey, which is all detection needs. True here, so that an output that does not
    #: say (a plug-in's) gets colour.
    takes_color: ClassVar[bool] = True

    @abstractmethod
    def write(self, result: PairResult) -> None:
        """Take one result."""

    def write_status(self, snapshot: dict[str, Any]) -> None:  # noqa: B027
        """Take one status snapshot of the daemon (only called when ``takes_status``)."""

    def write_robot(self, result: RobotResult) -> None:  # noqa: B027
        """Take one robot-frame result (only called when ``takes_robot``)."""

    def robot_wanted(self) -> bool:
        """Whether robot results are queued for this output (asked after ``attach_frames``).

        ``takes_robot`` by default; the JSON outputs want them only when a camera is mounted.
        """
        return self.takes_robot

    def attach_frames(self, frames: FrameTree) -> None:  # noqa: B027
        """Take the static frame tree (mounts, camera frames); called once, before the output starts.

        ``frames.static_edges(camera, T_color_ir)`` needs a pair's extrinsics, so an
        output that publishes the IR frames does so once a camera's first result arrives.
        """

    def serve(self, control: Control) -> None:  # noqa: B027
        """Offer ``control`` (cameras, status, emitter) to remote clients, if this output can."""

    def flush(self) -> None:  # noqa: B027
        """Push buffered data to its destination."""

    def close(self) -> None:  # noqa: B027
        """Flush and release resources; idempotent."""


@dataclass(frozen=True)
class OutputQueueConfig:
    """The bounded queue in front of one output."""

    size: int = field(
        default=64,
        metadata={**check(in_range(1, 100_000)), "doc": "results queued for this output"},
    )
    policy: QueuePolicy | None = field(
        default=None,
        metadata={
            "doc": "when full: drop_oldest (count and go on) or block (wait; only for "
            "recordings, see docs/architecture.md); null takes the output kind's default"
        },
    )


@dataclass(frozen=True)
class OutputConfig:
    """One configured output: its kind, its validated options and its queue."""

    kind: str
    options: Any
    queue: OutputQueueConfig = OutputQueueConfig()
