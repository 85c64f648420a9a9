"""``StreamLiveness``: when a device that stopped delivering frames counts as lost.

A backend names its streams, calls ``start`` when it has started streaming and
``frame`` for every frame a stream delivers, and calls ``check`` whenever a
read came back empty. Until every stream has delivered its first frame the
device gets a longer first-frame grace (a D435 takes about a second to start,
a Kinect's driver longer); from then on a stream that delivers nothing for
``lost_after_s`` makes ``check`` raise ``DeviceLostError``, naming the silent
stream(s) and for how long each has been quiet. A backend that does not tell
its streams apart uses one stream for all of them.

The clock is injectable so that the rule can be tested without sleeping.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Collection, Mapping

from ..errors import DeviceLostError

#: How long a device gets for its first frames after it starts streaming (a D435 takes about a second).
FIRST_FRAME_GRACE_S = 5.0


class StreamLiveness:
    """Per-stream silence tracking of one open device.

    Args:
        owner: what the error message starts with (the camera's name).
        streams: the streams tracked, each with the word the message uses for
            it (``{"color": "colour", "ir": "IR"}``); an empty word makes the
            message say "no frames".
        lost_after_s: silence, once every stream has delivered, after which the device is lost.
        first_frame_grace_s: the silence allowed before every stream has delivered
            its first frame (never less than ``lost_after_s``).
        clock: a monotonic clock in seconds.
    """

    def __init__(
        self,
        owner: str,
        streams: Mapping[str, str],
        lost_after_s: float,
        first_frame_grace_s: float = FIRST_FRAME_GRACE_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not streams:
            msg = "StreamLiveness needs at least one stream"
            raise ValueError(msg)
        self.owner = owner
        self.labels = dict(streams)
        self.lost_after_s = lost_after_s
        self.first_frame_grace_s = max(first_frame_grace_s, lost_after_s)
        self._clock = clock
        self._last_s: dict[str, float] = {}
        self._delivered: set[str] = set()
        self.start()

    def start(self) -> None:
        """Streaming (re)started: every stream's silence counts from now, under the first-frame grace."""
        now = self._clock()
        self._last_s = dict.fromkeys(self.labels, now)
        self._delivered = set()

    def frame(self, stream: str) -> None:
        """``stream`` delivered a frame now."""
        if stream not in self.labels:
            msg = f"{self.owner}: unknown stream {stream!r} (tracked: {', '.join(self.labels)})"
            raise ValueError(msg)
        self._last_s[stream] = self._clock()
        self._delivered.add(stream)

    @property
    def in_grace(self) -> bool:
        """True until every stream has delivered a frame since ``start``."""
        return len(self._delivered) < len(self.labels)

    @property
    def allowed_s(self) -> float:
        """The silence allowed now: the first-frame grace, or ``lost_after_s`` once every stream delivered."""
        return self.first_frame_grace_s if self.in_grace else self.lost_after_s

    def silent(self, ignore: Collection[str] = ()) -> dict[str, float]:
        """The streams quiet for longer than allowed, with their silence in seconds, longest first.

        ``ignore`` names streams that ended on purpose (a recording's last frame).
        """
        now, allowed = self._clock(), self.allowed_s
        quiet = {
            s: now - t for s, t in self._last_s.items() if s not in ignore and now - t > allowed
        }
        return dict(sorted(quiet.items(), key=lambda kv: kv[1], reverse=True))

    def check(
        self, source: str, hint: str | Callable[[], str] = "", ignore: Collection[str] = ()
    ) -> None:
        """Raise ``DeviceLostError`` if a stream has been silent for longer than allowed.

        The message reads ``<owner>: no <label> frames from <source> for <s> s``, naming the
        longest-silent stream, then ``, nor <label> frames for <s> s`` for each other silent
        one, then ``hint`` (a callable is only called when raising: a probe of the USB bus,
        say). ``ignore`` is as for ``silent``.
        """
        quiet = self.silent(ignore)
        if not quiet:
            return
        parts = []
        for i, (stream, quiet_s) in enumerate(quiet.items()):
            what = f"{self.labels[stream]} frames".lstrip()
            where = f" from {source}" if i == 0 else ""
            parts.append(f"{'no' if i == 0 else 'nor'} {what}{where} for {quiet_s:.1f} s")
        msg = f"{self.owner}: {', '.join(parts)}{hint() if callable(hint) else hint}"
        raise DeviceLostError(msg)
