"""A pair's two streams searched in regions of interest, IR guiding colour.

``PairSearch`` decides, per pair, where each stream is searched
(``stream.py``) and feeds the fused result back into its ``Predictor``:

- **IR** is searched around the markers predicted for the pair's stamp,
  with a discovery scan on the first pair IR is detected in at least
  ``discovery_every`` pairs after its last scan (with ``emitter_mode:
  interleaved`` and lit frames skipped, a scan on every second sequence
  number would otherwise always fall on the skipped ones).
- **Colour**, with ``guide: ir_first`` and the IR frame detected, waits for
  IR: every marker IR found this pair is carried into the colour frame
  (``T_color_ir`` and the IR pose) and projected through the colour camera,
  and colour is searched there and around the markers predicted from earlier
  pairs that IR did not find. The IR-found pose is of this very pair, so its
  region is tight (the pose's covariance, the extrinsic's uncertainty and the
  motion over the exposures' skew). Colour gets no discovery scan of its own;
  instead its whole image is searched every ``full_color_every`` pairs, for
  markers IR cannot see (a foil the D435's IR over-exposes, a paper marker).
  A pair whose IR frame is not detected (a lit frame under ``lit_ir_frames:
  skip``) searches colour on its own, as with ``guide: none``.
- With ``guide: none`` the two streams are searched at once, each around
  its own predictions with its own discovery scans.

Either stream is searched whole while nothing is predicted in it.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np

from ..assignment import assign_by_id
from ..detect import Detection, MarkerDetector
from ..frames import FramePair
from ..fuse import MarkerPose
from ..geometry import FloatArray, Transform
from ..small_arrays import norm
from .options import SearchConfig
from .predict import Prediction, Predictor
from .stream import StreamCost, search_stream

#: Added to an IR-found pose carried into colour (1 sigma): the factory extrinsic's
#: error (0.5 mm, 0.1 degrees) and motion between the two exposures.
_GUIDE_STD = (0.002, math.radians(0.5))


#: The colour stream's own frame (a Transform checks its matrix when made: made once).
_IDENTITY = Transform()


def _rotated(cov: FloatArray, R: FloatArray) -> FloatArray:
    out = np.empty((6, 6))
    for i in (0, 3):
        for j in (0, 3):
            out[i : i + 3, j : j + 3] = R @ cov[i : i + 3, j : j + 3] @ R.T
    return out


def guided_predictions(
    ir_dets: Sequence[Detection], T_color_ir: Transform, skew_s: float, speed_m_s: float = 2.0
) -> list[Prediction]:
    """Each IR detection's pose (every IPPE solution kept) as a colour-frame prediction."""
    out = []
    lin, ang = _GUIDE_STD
    lin = math.hypot(lin, speed_m_s * abs(skew_s))
    extra = np.diag([lin**2] * 3 + [ang**2] * 3)
    for det in ir_dets:
        if det.size_m is None:
            continue
        for cand in det.candidates[:2]:
            T = T_color_ir @ cand.T_cam_marker
            base = np.diag([0.005**2] * 3 + [math.radians(2.0) ** 2] * 3)
            cov = _rotated(cand.cov, T_color_ir.R) if cand.cov is not None else base
            out.append(Prediction(det.id, det.size_m, T, cov + extra, 0.0))
    return out


def with_color_offsets(
    guided: Sequence[Prediction], preds: Sequence[Prediction]
) -> list[Prediction]:
    """Guided predictions (IR's pose) placed where colour saw each marker: with the offset
    from IR's own pose to colour's, ``O_ir^-1 O_color``, of the marker's prediction from
    earlier pairs where both streams' offsets are known; as they are otherwise."""
    offsets = {
        p.id: p.offsets["ir"].inverse() @ p.offsets["color"]
        for p in preds
        if "ir" in p.offsets and "color" in p.offsets
    }
    return [replace(g, offsets={"color": offsets[g.id]}) if g.id in offsets else g for g in guided]


def _unguided(
    preds: Sequence[Prediction], ir_dets: Sequence[Detection], T_color_ir: Transform
) -> list[Prediction]:
    """The predictions from earlier pairs that none of IR's detections of this pair
    guides colour to: each detection takes a prediction of its id, one each
    (``assignment.assign_by_id``: the least summed distance), however far (a marker
    that turned back is still the one IR saw), so a copy of an id that IR did not
    see keeps its own, however near (two faces of a cube)."""
    ids, at = [], []
    for det in ir_dets:
        if det.best is not None:
            ids.append(det.id)
            at.append((T_color_ir @ det.best.T_cam_marker).t)

    def cost(i: int, j: int) -> float:
        return norm(preds[j].T_color_marker.t - at[i])

    matched = assign_by_id(ids, [p.id for p in preds], cost)
    taken = {j for j in matched if j is not None}
    return [p for j, p in enumerate(preds) if j not in taken]


class PairSearch:
    """Both streams of a pair searched by the ``detection.search`` options; thread-safe."""

    def __init__(self, config: SearchConfig, color: MarkerDetector, ir: MarkerDetector) -> None:
        self.config = config
        self.color = color
        self.ir = ir
        self.predictor = Predictor(config.accel_m_s2, config.spin_accel_rad_s2, config.lost_after_s)
        self._lock = threading.Lock()
        self._last_scan: dict[tuple[str, str], int] = {}

    def forget(self, camera: str) -> None:
        """Drop what is known of ``camera``: its markers and its scans' schedule."""
        self.predictor.forget(camera)
        with self._lock:
            for key in [k for k in self._last_scan if k[0] == camera]:
                del self._last_scan[key]

    def _due(self, pair: FramePair, stream: str) -> bool:
        """Whether this pair's ``stream`` gets a discovery scan: ``discovery_every`` of its
        sequence numbers after the last one that did (a sequence far behind it, a camera
        reopened, starts over; a pair just behind it came out of order and is not due)."""
        key = (pair.camera_name, stream)
        every = self.config.discovery_every
        with self._lock:
            last = self._last_scan.get(key)
            if last is None or pair.seq - last >= every or pair.seq < last - 2 * every - 8:
                self._last_scan[key] = pair.seq
                return True
            return False

    def _search(
        self,
        detector: MarkerDetector,
        pair: FramePair,
        preds: Sequence[Prediction],
        *,
        whole: bool,
        discover: bool,
    ) -> tuple[list[Detection], StreamCost]:
        c = self.config
        ir = detector.stream == "ir"
        frame = pair.ir if ir else pair.color
        T = pair.T_color_ir.inverse() if ir else _IDENTITY
        return search_stream(
            detector,
            frame,
            preds,
            T,
            whole=whole,
            discover=discover,
            padding_sigmas=c.padding_sigmas,
            discovery_scale=c.discovery_scale,
            max_area_fraction=c.max_area_fraction,
            in_place=c.in_place,
        )

    def detect(
        self, pair: FramePair, detect_ir: bool, pool: ThreadPoolExecutor | None
    ) -> tuple[list[Detection], list[Detection], StreamCost, StreamCost]:
        """Colour and IR detections of ``pair`` and what each search cost."""
        c = self.config
        preds = self.predictor.predict(pair.camera_name, pair.stamp_ns)
        discover = self._due(pair, "color")
        ir_discover = self._due(pair, "ir") if detect_ir else False
        if c.guide == "ir_first" and detect_ir:
            ir_dets, ir_cost = self._search(self.ir, pair, preds, whole=False, discover=ir_discover)
            guided = with_color_offsets(
                guided_predictions(ir_dets, pair.T_color_ir, pair.skew_ns / 1e9), preds
            )
            color_preds = guided + _unguided(preds, ir_dets, pair.T_color_ir)
            whole = pair.seq % c.full_color_every == 0
            color_dets, color_cost = self._search(
                self.color, pair, color_preds, whole=whole, discover=False
            )
            return color_dets, ir_dets, color_cost, ir_cost
        future = (
            pool.submit(self._search, self.color, pair, preds, whole=False, discover=discover)
            if pool
            else None
        )
        ir_dets, ir_cost = (
            self._search(self.ir, pair, preds, whole=False, discover=ir_discover)
            if detect_ir
            else ([], StreamCost())
        )
        color_dets, color_cost = (
            future.result()
            if future
            else self._search(self.color, pair, preds, whole=False, discover=discover)
        )
        return color_dets, ir_dets, color_cost, ir_cost

    def observe(self, pair: FramePair, markers: Sequence[MarkerPose]) -> None:
        """The pair's fused markers, for the predictions of the pairs that follow."""
        items = []
        streams: dict[int, dict[str, Transform]] = {}
        for m in markers:
            sp = m.color or m.ir
            size = sp.detection.size_m if sp is not None else None
            if size is None:
                continue
            items.append((m.id, size, m.T_color_marker, m.cov))
            # A stream's own pose, where fusion took it (weight 0: the streams disagreed and
            # the other was chosen, or an IPPE flip): where that stream will see the marker.
            own = {"color": m.color, "ir": m.ir}
            streams[m.id] = {
                k: v.T_color_marker for k, v in own.items() if v is not None and v.weight > 0.0
            }
        self.predictor.observe(pair.camera_name, pair.stamp_ns, items, streams)
