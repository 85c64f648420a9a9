"""The ``Camera`` interface every backend implements.

``read`` is a template method: the base class checks state, owns the timeout,
the counters, the pair sequence numbers and the clock, and puts every pair's
capture time on the host clock (``host_time.HostTime``, by the colour frame's
``timestamp_domain``; an option ``latency_ms`` of a backend's options is the
constant latency it subtracts). A backend implements only the narrow hooks
``_open``, ``_close`` and ``_read_pair``. Options are a
backend's own frozen dataclass, validated on construction (unknown keys are
errors).
"""

from __future__ import annotations

import time
import weakref
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from types import TracebackType
from typing import Any, ClassVar, Literal, Self, TypeVar

from ..errors import CameraError, EndOfStreamError, FrameTimeoutError
from ..frames import FramePair
from ..host_time import ClockState, HostTime
from ..schema import parse

#: A backend's choice of colour images: ``bgr`` in colour, ``grey`` as 8-bit grey (all
#: detection needs), ``auto`` grey unless an output takes colour (``Camera.grey_color``).
ColorChoice = Literal["auto", "bgr", "grey"]

C = TypeVar("C")


@dataclass(frozen=True)
class DeviceInfo:
    """What a camera is.

    Attributes:
        backend: registry name of the backend.
        model: device model (``Intel RealSense D435``, ``replay of fakes/d435.mcap``).
        serial: serial number, empty when not known.
        firmware: firmware version, empty when not known.
        connection: how it is attached (``USB 3.2``, ``file``, ``synthetic``).
    """

    backend: str
    model: str
    serial: str = ""
    firmware: str = ""
    connection: str = ""


@dataclass
class CameraStats:
    """Counters the base class and the backend keep while a camera is open."""

    pairs: int = 0
    timeouts: int = 0
    errors: int = 0
    unpaired_color: int = 0
    unpaired_ir: int = 0
    dropped_frames: int = 0
    last_skew_ns: int | None = None
    max_abs_skew_ns: int = 0
    last_pair_host_ns: int | None = None


class Camera(ABC):
    """A source of synchronised colour + IR frame pairs.

    Subclasses set ``Options`` (a dataclass) and implement the hooks. Use as a
    context manager, or call ``open`` and ``close`` (both idempotent)::

        with ReplayCamera(source="fakes/d435.mcap", speed=0) as cam:
            pair = cam.read(timeout=1.0)
    """

    #: The backend's options dataclass.
    Options: ClassVar[type]
    #: Registry name; set on the class by the registry when loaded.
    backend_name: ClassVar[str] = ""
    #: The option a camera URL's target fills (``replay:FILE`` fills ``source``).
    url_target: ClassVar[str | None] = None

    _open_cameras: ClassVar[weakref.WeakSet[Camera]] = weakref.WeakSet()

    def __init__(
        self,
        name: str = "camera",
        options: Any = None,
        *,
        base_dir: Path | None = None,
        clock: Callable[[], int] = time.time_ns,
        **kwargs: Any,
    ) -> None:
        """Create (not open) a camera.

        Args:
            name: the configured camera name, used in outputs and messages.
            options: a ready ``Options`` instance; or pass the options as keywords.
            base_dir: where relative paths in the options are resolved.
            clock: host clock in nanoseconds (injected by tests).
            **kwargs: options by name; unknown names raise ``ConfigError``.
        """
        if options is not None and kwargs:
            msg = "pass options either as an Options object or as keywords, not both"
            raise TypeError(msg)
        self.name = name
        self.options = (
            options if options is not None else parse(self.Options, kwargs, name, base_dir=base_dir)
        )
        self.stats = CameraStats()
        self._clock = clock
        #: Maps device stamps to the host clock; used only by the thread that reads.
        self.host_time = HostTime(float(getattr(self.options, "latency_ms", 0.0) or 0.0))
        self._is_open = False
        self._seq = 0
        #: Whether anything after detection wants the colour image in colour (a record
        #: or live-view output). The daemon sets it before it starts the camera; a
        #: backend that pays to make colour (a replay decoding JPEG) may deliver grey,
        #: all detection needs, when it is False. Others ignore it.
        self.color_wanted = True

    def grey_color(self, choice: ColorChoice) -> bool:
        """Whether a backend's colour option ``choice`` (replay's ``color_decode``, the
        cameras' ``color_format``) delivers colour as 8-bit grey: ``grey`` always, ``bgr``
        never, ``auto`` when no output takes colour images (``color_wanted``)."""
        return choice == "grey" or (choice == "auto" and not self.color_wanted)

    # -- lifecycle ----------------------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        """True between a successful ``open`` and ``close``."""
        return self._is_open

    def open(self) -> Self:
        """Connect to the device and start streaming; does nothing when already open."""
        if not self._is_open:
            self.stats = CameraStats()
            self._seq = 0
            self.host_time.restart()
            self._open()
            self._is_open = True
            Camera._open_cameras.add(self)
        return self

    def close(self) -> None:
        """Stop streaming and release the device; does nothing when already closed."""
        if self._is_open:
            self._is_open = False
            Camera._open_cameras.discard(self)
            self._close()

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @classmethod
    def open_cameras(cls) -> list[Camera]:
        """Every camera currently open in this process (tests use it to find leaks)."""
        return list(Camera._open_cameras)

    # -- reading ------------------------------------------------------------------------------

    def read(self, timeout: float | None = 1.0) -> FramePair:
        """The next frame pair.

        Args:
            timeout: seconds to wait; None waits as long as the backend allows.

        Raises:
            FrameTimeoutError: no pair within ``timeout`` (counted in ``stats.timeouts``).
            EndOfStreamError: a finite source has no more pairs.
            DeviceLostError: the device went away; close and reopen to recover.
            CameraError: the camera is not open, or another device failure.
        """
        if not self._is_open:
            msg = f"camera {self.name!r} is not open"
            raise CameraError(msg)
        try:
            pair = self._read_pair(timeout)
        except EndOfStreamError:
            raise
        except CameraError:
            self.stats.errors += 1
            raise
        if pair is None:
            self.stats.timeouts += 1
            msg = f"camera {self.name!r}: no frame pair within {timeout} s"
            raise FrameTimeoutError(msg)
        pair = self.host_time.stamp(replace(pair, camera_name=self.name, seq=self._seq))
        self._seq += 1
        st = self.stats
        st.pairs += 1
        st.last_skew_ns = pair.skew_ns
        st.max_abs_skew_ns = max(st.max_abs_skew_ns, abs(pair.skew_ns))
        st.last_pair_host_ns = self._clock()
        return pair

    def pairs(self, timeout: float | None = 1.0, limit: int | None = None) -> Iterator[FramePair]:
        """Iterate over pairs until the source ends (or ``limit`` pairs)."""
        n = 0
        while limit is None or n < limit:
            try:
                yield self.read(timeout)
            except EndOfStreamError:
                return
            n += 1

    def clock_state(self) -> ClockState:
        """How this camera's stamps are put on the host clock (for its status)."""
        return self.host_time.state()

    def now_ns(self) -> int:
        """The host clock, for stamping frames as they arrive."""
        return self._clock()

    # -- description --------------------------------------------------------------------------

    @property
    def can_wait(self) -> bool:
        """True when the source can wait for its reader: nothing is lost by reading late.

        False (the default) for a device, whose frames come at its own pace: when
        the reader falls behind, pairs must be dropped. True for a recording read as
        fast as it is consumed. The daemon chooses a camera's lane policy by it
        (``queue: auto``): ``block`` when it can wait, ``drop_oldest`` otherwise.
        """
        return False

    @property
    def info(self) -> DeviceInfo:
        """What this camera is (more is known once it is open)."""
        return DeviceInfo(self.backend_name or type(self).__name__, type(self).__name__)

    def scene_description(self) -> dict[str, Any] | None:
        """What the source knows of the markers (``dictionary``, ``sizes_m``), else None."""
        return None

    def capability(self, kind: type[C]) -> C | None:
        """The capability object of type ``kind`` when this camera has it, else None."""
        for cap in self._capabilities():
            if isinstance(cap, kind):
                return cap
        return None

    def _capabilities(self) -> tuple[object, ...]:
        """Capability objects this camera offers now; override to add some."""
        return ()

    # -- hooks --------------------------------------------------------------------------------

    @abstractmethod
    def _open(self) -> None:
        """Connect and start streaming; raise a ``CameraError`` subclass on failure."""

    @abstractmethod
    def _close(self) -> None:
        """Stop and release everything; must not raise."""

    @abstractmethod
    def _read_pair(self, timeout: float | None) -> FramePair | None:
        """Return the next pair, None on timeout, or raise ``EndOfStreamError`` / ``DeviceLostError``."""

    def __repr__(self) -> str:
        state = "open" if self._is_open else "closed"
        return f"<{type(self).__name__} {self.name!r} {state}>"
