"""The ``Output`` interface: where results go.

An output receives every result of every camera, in sequence order per camera,
always from one thread: its own (see ``worker.py``), so a slow output holds up
nothing but itself. ``write`` is the one method an output must implement; the
others have do-nothing defaults. An output that publishes the daemon's status
sets ``takes_status`` and implements ``write_status``; one that offers remote
control (a transport such as Zenoh) implements ``serve``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Literal

from ..schema import check, in_range

if TYPE_CHECKING:
    from ..control import Control
    from ..result import PairResult

QueuePolicy = Literal["drop_oldest", "block"]


class Output(ABC):
    """Receives results from its own thread; see the module docstring."""

    #: Shown in logs and status; outputs that can appear twice make it unique (``jsonl:FILE``).
    name: str = "output"
    #: True when ``write_status`` does something (the daemon sends status snapshots then).
    takes_status: ClassVar[bool] = False

    @abstractmethod
    def write(self, result: PairResult) -> None:
        """Take one result."""

    def write_status(self, snapshot: dict[str, Any]) -> None:  # noqa: B027
        """Take one status snapshot of the daemon (only called when ``takes_status``)."""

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
