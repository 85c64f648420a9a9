"""Put every pair's capture time on the host clock, by its timestamp domain.

A camera stamps its frames on a clock of its own; TF, ROS time and the other
cameras of the robot use the host's. ``HostTime`` (one per camera, used only by
that camera's reading thread) turns the colour frame's device stamp into
``FramePair.host_stamp`` and says how in ``FramePair.stamp_source``:

=================  =================================================================
``stamp_source``   when, and how
=================  =================================================================
``global_time``    RealSense ``global_time``: the SDK already put the stamp on the
                   host clock (its own offset and drift estimate); taken as it is.
``system_time``    RealSense ``system_time``: the host time the SDK received the
                   frame; taken less ``latency_ms``.
``mapped``         any other device clock (RealSense ``hardware_clock``, the Kinect
                   V2's OpenNI2 stamps, a domain this module does not know, or none):
                   mapped by ``ClockMapper`` from the frames' arrival times, less
                   ``latency_ms``.
``recorded``       set by the replay backend: a recording's header stamp, which is
                   already host (ROS) time; kept.
``synthetic``      set by the synthetic backend: its simulated clock (see there); kept.
=================  =================================================================

A pair whose backend set ``host_stamp`` itself keeps it. ``latency_ms`` is the
constant part of the delay from exposure to arrival (USB transfer, driver
buffering). Arrival times cannot reveal it: a frame that took 5 ms on every
occasion looks exactly like one captured 5 ms later. It defaults to 0, which
stamps each frame with its earliest possible arrival; set it per camera when it
was measured (a blinking LED filmed against the host clock, or the vendor's
figure).

**The mapping** (``ClockMapper``). A frame captured at device time ``d``
arrives at host time ``a = offset + (1 + drift) * d + latency + delay``, where
``delay >= 0`` is whatever the scheduler, the USB stack and the SDK's queues
added this time. Delays are never negative, so the points ``(d, a - d)`` lie
on or above the line ``offset + drift * d + latency``; the line is their lower
envelope (the passive clock synchronisation of Moon, Skelly and Towsley, and
of the lower-bound fits used for network clocks). The mapper keeps, for each
block of ``block_s`` of device time, the point with the smallest ``a - d``
(one comparison per frame), keeps the blocks of the last ``window_s``, and
fits the line as the lower convex hull's edge under the window's middle: the
line below every point that lies highest there, which is the least-squares
sense of "as close to the points as causality allows". A burst of late frames
only raises points above the envelope and changes nothing. Cost per frame:
O(1), plus a hull over at most ``window_s / block_s`` points when a block
closes or a frame arrives below the line; memory is bounded by the window.

- *Before it settles*: until the window spans ``drift_after_s`` (2 s) the
  drift is taken as zero and the line is the lowest point seen; the state says
  ``settled: false``. The very first frame is stamped with its own arrival (its
  delay is its error); within half a second a frame with little delay has
  usually come. Measured figures are in docs/user-guide.md (Timestamps).
- *Device clock resets, jumps and wraps*: a device stamp that goes backwards,
  a frame that would have arrived more than ``reset_ms`` before it was
  captured, or frames that arrive more than ``reset_ms`` late for
  ``reset_after_s`` on end, mean the line no longer holds: the mapper starts
  again from that frame (``resets`` counts it). A clock known to wrap
  (``wrap_ns``: RealSense ``hardware_clock`` is a 32-bit microsecond counter)
  is unwrapped instead when the wrapped stamp fits the line.
- *A device clock that stops* (every stamp 0, or the same value on end, from a
  driver that does not fill it in): a frame whose device stamp equals the one
  before while more than ``reset_ms`` of arrivals have passed since the stamp
  last moved carries no timing; it is stamped with its arrival less
  ``latency_ms`` and left out of the fit (``stopped`` counts them). Repeated
  stamps within ``reset_ms`` (a frame sent twice) are mapped as usual.
- *Stamps never run backwards*: a refit may move the line by a few
  microseconds; a stamp is never earlier than the one before, and never later
  than the frame's own arrival less ``latency_ms``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
from typing import Any

from .frames import FramePair

#: Domains whose stamps are already on the host clock (RealSense names).
PASS_THROUGH = ("global_time", "system_time")
#: Domains whose stamps wrap, and their period in nanoseconds (RealSense's 32-bit us counter).
WRAPS_NS = {"hardware_clock": (1 << 32) * 1000}
#: The largest drift the fit believes: 2 %. Crystals are within 100 ppm, the Kinect V2's
#: frame counter is 1100 ppm off; a clock 1 % off (a counter multiplied by the wrong
#: period) must still map, and a steeper slope over two seconds is jitter, not drift.
MAX_DRIFT_PPM = 20000.0
#: How many recent residuals the state's percentile is taken over.
RESIDUALS_KEPT = 300


@dataclass(frozen=True)
class ClockState:
    """How a camera's stamps are being put on the host clock (``status.cameras.<name>.clock``).

    Attributes:
        source: the ``stamp_source`` of the last pair ("" before the first).
        offset_ms: host minus device stamp at the last pair, ms (0 when passed through).
        drift_ppm: how much faster the host clock runs than the device's, ppm.
        residual_p99_ms: 99th percentile of arrival minus host stamp minus
            ``latency_ms`` over the last pairs: the scheduling jitter above the
            envelope; None for recorded or synthetic stamps, or before any pair.
        settled: the drift is estimated (not assumed zero); always True unless mapped.
        resets: times the mapping started again after a device clock reset or jump.
        latency_ms: the configured constant latency subtracted.
    """

    source: str = ""
    offset_ms: float = 0.0
    drift_ppm: float = 0.0
    residual_p99_ms: float | None = None
    settled: bool = True
    resets: int = 0
    latency_ms: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        """The state as status JSON."""
        return {
            "source": self.source,
            "offset_ms": round(self.offset_ms, 6),
            "drift_ppm": round(self.drift_ppm, 3),
            "residual_p99_ms": (
                None if self.residual_p99_ms is None else round(self.residual_p99_ms, 3)
            ),
            "settled": self.settled,
            "resets": self.resets,
            "latency_ms": self.latency_ms,
        }


def _p99_ms(values: deque[int]) -> float | None:
    if not values:
        return None
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))] / 1e6


class ClockMapper:
    """Maps one device clock to the host clock from frame arrival times; see the module docstring.

    Not thread-safe: one mapper belongs to one camera's reading thread.
    """

    def __init__(
        self,
        *,
        latency_ns: int = 0,
        window_s: float = 60.0,
        block_s: float = 0.5,
        drift_after_s: float = 2.0,
        reset_ms: float = 100.0,
        reset_after_s: float = 1.0,
        max_drift_ppm: float = MAX_DRIFT_PPM,
        wrap_ns: int | None = None,
    ) -> None:
        if not 0 < block_s < window_s:
            msg = f"ClockMapper: need 0 < block_s < window_s, got {block_s} and {window_s}"
            raise ValueError(msg)
        self.latency_ns = int(latency_ns)
        self.block_ns = round(block_s * 1e9)
        self.drift_after_ns = round(drift_after_s * 1e9)
        self.reset_ns = round(reset_ms * 1e6)
        self.reset_after_ns = round(reset_after_s * 1e9)
        self.max_drift = max_drift_ppm * 1e-6
        self.wrap_ns = wrap_ns
        self.resets = 0
        #: Frames stamped by their arrival because the device stamp had stopped advancing.
        self.stopped = 0
        self._advanced_a = 0  # arrival of the last frame whose device stamp moved on
        # Closed blocks' lowest points (x, z): x = device ns since the anchor,
        # z = (arrival - device) ns minus the anchor's. Python ints: exact.
        self._blocks: deque[tuple[int, int]] = deque(maxlen=max(2, round(window_s / block_s)))
        self._residuals: deque[int] = deque(maxlen=RESIDUALS_KEPT)
        self._started = False
        self._anchor_d = 0
        self._anchor_off = 0
        self._wraps = 0
        self._clear()

    def _clear(self) -> None:
        self._blocks.clear()
        self._block_start = 0
        self._block_min: tuple[int, int] = (0, 0)
        self._x_ref = 0.0
        self._z_ref = 0.0
        self._slope = 0.0
        self._settled = False
        self._last_x: int | None = None
        self._last_host: int | None = None
        self._late_since: int | None = None
        self._late_count = 0

    def restart(self) -> None:
        """Forget the estimate (the camera was reopened); not counted as a reset."""
        self._started = False
        self._wraps = 0
        self._residuals.clear()
        self._clear()

    # -- mapping ------------------------------------------------------------------------------

    def map(self, device_ns: int, arrival_ns: int) -> int:
        """The host time at which the frame stamped ``device_ns`` (arrived ``arrival_ns``) was taken."""
        d = int(device_ns) + self._wraps * (self.wrap_ns or 0)
        a = int(arrival_ns)
        if not self._started:
            self._start(d, a)
        x = d - self._anchor_d
        if self._last_x is not None and x < self._last_x:
            if self._unwraps(d, a):
                d += self.wrap_ns or 0
                x = d - self._anchor_d
            else:
                x = self._reset(d, a)
        if self._last_x is not None and x == self._last_x and a - self._advanced_a > self.reset_ns:
            return self._by_arrival(a)
        if self._last_x is None or x != self._last_x:
            self._advanced_a = a
        z = a - d - self._anchor_off
        r = z - self._line(x)
        if r < -self.reset_ns:
            x = self._reset(d, a)
            z, r = 0, 0
        elif r > self.reset_ns:
            self._late_count += 1
            if self._late_since is None:
                self._late_since = x
            elif x - self._late_since >= self.reset_after_ns and self._late_count >= 5:
                x = self._reset(d, a)
                z, r = 0, 0
        else:
            self._late_since = None
            self._late_count = 0
        self._add(x, z, refit=r < 0)
        envelope = d + self._anchor_off + round(self._line(x))
        host = min(envelope, a) - self.latency_ns
        if self._last_host is not None and x >= (self._last_x or 0):
            host = max(host, self._last_host)
        self._last_x = x
        self._last_host = host
        self._residuals.append(a - self.latency_ns - host)
        return host

    def _by_arrival(self, a: int) -> int:
        """A frame of a device clock that has stopped: stamped by its arrival (see the docstring)."""
        self.stopped += 1
        host = a - self.latency_ns
        if self._last_host is not None:
            host = max(host, self._last_host)
        self._last_host = host
        self._residuals.append(a - self.latency_ns - host)
        return host

    def _start(self, d: int, a: int) -> None:
        self._started = True
        self._advanced_a = a
        self._anchor_d = d
        self._anchor_off = a - d
        self._clear()  # the first block starts with this frame, at x = z = 0

    def _reset(self, d: int, a: int) -> int:
        """Start again from this frame; returns its x (0)."""
        self.resets += 1
        self._start(d, a)
        return 0

    def _unwraps(self, d: int, a: int) -> bool:
        """True (and the wrap counted) when ``d`` plus one wrap period fits the line."""
        if self.wrap_ns is None:
            return False
        x = d + self.wrap_ns - self._anchor_d
        z = a - (d + self.wrap_ns) - self._anchor_off
        if abs(z - self._line(x)) <= self.reset_ns:
            self._wraps += 1
            return True
        return False

    def _line(self, x: int) -> float:
        return self._z_ref + self._slope * (x - self._x_ref)

    # -- the envelope ---------------------------------------------------------------------------

    def _add(self, x: int, z: int, *, refit: bool) -> None:
        if x - self._block_start >= self.block_ns:
            self._blocks.append(self._block_min)
            self._block_start = x
            self._block_min = (x, z)
            refit = True
        elif z < self._block_min[1]:
            self._block_min = (x, z)
        if refit:
            self._fit()

    def _fit(self) -> None:
        points = [*self._blocks, self._block_min]
        span = points[-1][0] - points[0][0]
        if len(points) < 2 or span < self.drift_after_ns:
            # Too short to tell drift from jitter: the lowest point, level.
            self._settled = False
            self._slope = 0.0
            self._x_ref, self._z_ref = 0.0, float(min(p[1] for p in points))
            return
        hull = _lower_hull(points)
        middle = points[0][0] + span / 2
        k = 0
        while k < len(hull) - 2 and hull[k + 1][0] <= middle:
            k += 1
        (x0, z0), (x1, z1) = hull[k], hull[k + 1]
        slope = (z1 - z0) / (x1 - x0)
        slope = max(-self.max_drift, min(self.max_drift, slope))
        self._settled = True
        self._slope = slope
        self._x_ref, self._z_ref = float(x0), float(z0)

    # -- state ----------------------------------------------------------------------------------

    @property
    def settled(self) -> bool:
        """True once the drift is estimated from a long enough window."""
        return self._settled

    @property
    def drift_ppm(self) -> float:
        """How much faster the host clock runs than the device's, in ppm."""
        return self._slope * 1e6

    def offset_ns(self) -> int:
        """Host stamp minus device stamp at the last frame (0 before any)."""
        if not self._started or self._last_x is None:
            return 0
        return self._anchor_off + round(self._line(self._last_x)) - self.latency_ns

    def residual_p99_ms(self) -> float | None:
        """99th percentile of the recent frames' arrival delay above the envelope, ms."""
        return _p99_ms(self._residuals)


def _lower_hull(points: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """The lower convex hull of points sorted by x (Andrew's monotone chain), exact in ints."""
    hull: list[tuple[int, int]] = []
    for p in points:
        while len(hull) >= 2:
            (ox, oz), (ax, az) = hull[-2], hull[-1]
            if (ax - ox) * (p[1] - oz) - (az - oz) * (p[0] - ox) <= 0:
                hull.pop()
            else:
                break
        if not hull or p[0] > hull[-1][0]:
            hull.append(p)
        elif p[1] < hull[-1][1]:
            hull[-1] = p
    return hull


class HostTime:
    """One camera's host stamps: picks the rule by the pair's timestamp domain.

    Not thread-safe: it belongs to the camera's reading thread (``Camera.read``).
    """

    def __init__(self, latency_ms: float = 0.0) -> None:
        self.latency_ms = float(latency_ms)
        self._mappers: dict[str, ClockMapper] = {}
        self._source = ""
        self._residuals: deque[int] = deque(maxlen=RESIDUALS_KEPT)
        self._last: tuple[int, int] = (0, 0)  # (device, host) of the last pair
        self._domain = ""
        self._resets_before = 0

    @property
    def latency_ns(self) -> int:
        """``latency_ms`` in nanoseconds."""
        return round(self.latency_ms * 1e6)

    def restart(self) -> None:
        """Forget every estimate (the camera was reopened: its clock may have restarted)."""
        self._resets_before += sum(m.resets for m in self._mappers.values())
        self._mappers.clear()
        self._residuals.clear()
        self._source = ""

    def stamp(self, pair: FramePair) -> FramePair:
        """``pair`` with ``host_stamp`` and ``stamp_source`` set (kept when the backend set them)."""
        if pair.host_stamp is not None:
            self._source = pair.stamp_source
            self._last = (pair.stamp_ns, int(pair.host_stamp))
            return pair
        color = pair.color
        domain = str(color.metadata.get("timestamp_domain", ""))
        arrival = color.host_stamp_ns
        if domain == "global_time":
            host, source = color.stamp_ns, domain
        elif domain == "system_time":
            host, source = color.stamp_ns - self.latency_ns, domain
        else:
            host, source = self._mapper(domain).map(color.stamp_ns, arrival), "mapped"
            self._domain = domain
        if source != "mapped":
            self._residuals.append(arrival - self.latency_ns - host)
        self._source = source
        self._last = (color.stamp_ns, host)
        return replace(pair, host_stamp=host, stamp_source=source)

    def _mapper(self, domain: str) -> ClockMapper:
        mapper = self._mappers.get(domain)
        if mapper is None:
            mapper = ClockMapper(latency_ns=self.latency_ns, wrap_ns=WRAPS_NS.get(domain))
            self._mappers[domain] = mapper
        return mapper

    def state(self) -> ClockState:
        """The current mapping, for the camera's status."""
        resets = self._resets_before + sum(m.resets for m in self._mappers.values())
        if self._source == "mapped":
            m = self._mappers[self._domain]
            return ClockState(
                "mapped",
                m.offset_ns() / 1e6,
                m.drift_ppm,
                m.residual_p99_ms(),
                m.settled,
                resets,
                self.latency_ms,
            )
        if self._source in ("", "recorded", "synthetic"):
            offset = (self._last[1] - self._last[0]) / 1e6 if self._source else 0.0
            return ClockState(self._source, offset, 0.0, None, True, resets, self.latency_ms)
        return ClockState(
            self._source,
            (self._last[1] - self._last[0]) / 1e6,
            0.0,
            _p99_ms(self._residuals),
            True,
            resets,
            self.latency_ms,
        )
