"""The live view's topics, and the rate limit of each camera's images.

=====================================  ===========================  ==================================
topic                                  schema                       frame
=====================================  ===========================  ==================================
``/<camera>/color/image/compressed``   foxglove.CompressedImage     ``<prefix>color_optical_frame``
``/<camera>/color/annotations``        foxglove.ImageAnnotations    (pixels of that image)
``/<camera>/color/camera_info``        foxglove.CameraCalibration   ``<prefix>color_optical_frame``
``/<camera>/ir/image/compressed``      foxglove.CompressedImage     ``<prefix>ir_optical_frame``
``/<camera>/ir/annotations``           foxglove.ImageAnnotations    (pixels of that image)
``/<camera>/ir/camera_info``           foxglove.CameraCalibration   ``<prefix>ir_optical_frame``
``/<camera>/markers``                  foxglove.SceneUpdate         ``<prefix>color_optical_frame``
``/markers``                           foxglove.SceneUpdate         the output frame (``base_link``)
``/tf``                                foxglove.FrameTransforms     markers: optical / output frame
``/tf_static``                         foxglove.FrameTransforms     the frame tree
``/retrocam/status``                   JSON (no schema)             the daemon's status snapshot
=====================================  ===========================  ==================================

Frame ids are ``frame_ids.py``'s and the TF edges those of the ROS 2 output
(``ros2/tf.py``): per pair ``<prefix>color_optical_frame -> <prefix>marker_<id>``,
per robot-frame result ``<output frame> -> marker_<id>``. So a user sees one
tree in Foxglove whether it comes from this output, from ROS 2 or from a
recording. ``camera_info`` holds the intrinsics of the image as sent (scaled
with it), so Foxglove's 3D panel can place the image in the scene. The images
are ``image`` rather than ``image_raw`` (the name recordings use) because they
are not raw: the IR one is the tone-mapped image the detector searched, and
both may be scaled.

``/<camera>/...`` topics are advertised when the camera's first result
arrives; ``/markers`` when the first robot-frame result in the output frame
does.
"""

from __future__ import annotations

from collections import deque

STATUS = "/retrocam/status"
TF = "/tf"
TF_STATIC = "/tf_static"
MARKERS = "/markers"


def image_topic(camera: str, stream: str) -> str:
    """``/<camera>/<stream>/image/compressed``."""
    return f"/{camera}/{stream}/image/compressed"


def annotations_topic(camera: str, stream: str) -> str:
    """``/<camera>/<stream>/annotations``."""
    return f"/{camera}/{stream}/annotations"


def camera_info_topic(camera: str, stream: str) -> str:
    """``/<camera>/<stream>/camera_info`` (realsense-ros's name)."""
    return f"/{camera}/{stream}/camera_info"


def markers_topic(camera: str) -> str:
    """``/<camera>/markers``."""
    return f"/{camera}/markers"


class Rate:
    """At most ``hz`` events per second on average, from a faster source.

    ``due(now)`` is True when the next event is due; the due time then moves by one
    period, not to ``now``, so a 30 Hz source limited to 10 Hz gives every third
    frame despite jitter instead of every fourth. After a gap longer than a period
    (no frames, nobody subscribed) the schedule restarts at ``now``.
    """

    def __init__(self, hz: float) -> None:
        self.period = 1.0 / float(hz)
        self._next: float | None = None

    def due(self, now: float) -> bool:
        """True when an event at ``now`` is within the rate (and counts it)."""
        if self._next is not None and now < self._next:
            return False
        if self._next is None or now - self._next > self.period:
            self._next = now + self.period
        else:
            self._next += self.period
        return True


class Lifetime:
    """How long the 3D markers of one topic live in Foxglove: past the next update.

    Foxglove's 3D panel removes an entity ``lifetime`` after it *received* it. Each
    update deletes the older entities of its topic first, so a marker no longer seen
    goes at once, whatever the lifetime; the lifetime only decides how long the last
    markers stay after updates stop (a camera that stalls, the daemon ending). It must
    therefore outlast the interval between updates, or a slow camera's markers blink:
    at a pair every 1.2 s (a loaded machine, a low frame rate) a fixed 0.5 s would show
    them for 0.5 s and hide them for 0.7 s.

    ``update(now)`` is called per update and gives ``factor`` times the longest of the
    last ``window`` intervals, at least ``least`` (the RViz markers' 0.5 s, what a 15-30
    fps camera gets) and at most ``most``, so stale markers never stay longer than that.
    """

    def __init__(
        self, least: float, most: float = 5.0, window: int = 8, factor: float = 2.5
    ) -> None:
        self.least, self.most, self.factor = float(least), float(most), float(factor)
        self._intervals: deque[float] = deque(maxlen=window)
        self._last: float | None = None

    def update(self, now: float) -> float:
        """Record an update at ``now`` (seconds, monotonic); the lifetime to give it."""
        if self._last is not None and now > self._last:
            self._intervals.append(now - self._last)
        self._last = now
        longest = max(self._intervals, default=0.0)
        return min(self.most, max(self.least, self.factor * longest))
