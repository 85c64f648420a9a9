"""The words beside a pair's pictures: each marker's pose, distance and sources.

``pair_lines`` describes one result; ``text_panel`` draws lines into a
block of a given size. Poses are the published ones, in the colour optical
frame (x right, y down, z forward), as the output contract gives them;
roll, pitch and yaw are the fixed-axis x-y-z angles of that rotation
(``R = Rz(yaw) Ry(pitch) Rx(roll)``, the inverse of
``Transform.from_euler_xyz``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..contract import SOURCE_NAMES
from ..geometry import FloatArray
from ..result import PairResult

if TYPE_CHECKING:
    from ..fuse import MarkerPose

from .draw import BGR, TEXT, Image, font_for, put_text, text_size

DETAIL: BGR = (200, 200, 200)
WARN: BGR = (0, 160, 255)
BACKGROUND: BGR = (40, 40, 40)


@dataclass(frozen=True)
class Line:
    """One line of a panel and its colour."""

    text: str
    colour: BGR = TEXT


def rpy_deg(R: FloatArray) -> tuple[float, float, float]:
    """Roll, pitch, yaw in degrees of ``R = Rz(yaw) Ry(pitch) Rx(roll)``; pitch in
    [-90, 90]. At pitch +-90 (gimbal lock) roll is reported 0 and yaw takes it all."""
    R = np.asarray(R, dtype=np.float64)
    s = float(np.clip(-R[2, 0], -1.0, 1.0))
    pitch = math.asin(s)
    if abs(s) < 1.0 - 1e-12:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    else:
        roll = 0.0
        yaw = math.atan2(-R[0, 1], R[1, 1])
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


def signed(value: float, digits: int) -> str:
    """``value`` with its sign and ``digits`` decimals; one that rounds to zero is
    ``+0.0``, not ``-0.0`` (a roll of -0.04 degrees is no rotation the other way)."""
    rounded = round(value, digits) + 0.0  # -0.0 + 0.0 is +0.0
    return f"{rounded:+.{digits}f}"


def _sources(names: tuple[str, ...]) -> str:
    return "+".join(SOURCE_NAMES.get(s, s) for s in names)


def _agreement(m: MarkerPose) -> tuple[str, bool]:
    """Whether the two streams' poses agree, in a few words, and whether that is a warning."""
    if m.consistent is not None and m.streams_d2 is not None:
        word = "consistent" if m.consistent else "INCONSISTENT"
        return f"{word} (d2 {m.streams_d2:.1f})", not m.consistent
    if m.agreement_deg is not None:
        return f"{m.agreement_deg:.1f} deg apart", False
    return "", False


def marker_lines(result: PairResult) -> list[Line]:
    """Three lines per published marker: id, distance, sources and whether the two
    streams' poses are consistent (their squared Mahalanobis distance ``d2`` within the
    fusion's gate; without covariances, the angle between them); position; roll, pitch,
    yaw. Then markers detected but not published; "no markers" when there is nothing."""
    out: list[Line] = []
    for m in result.markers:
        T = m.T_color_marker
        x, y, z = (float(v) for v in T.t)
        roll, pitch, yaw = rpy_deg(T.R)
        agreement, warn = _agreement(m)
        head = f"#{m.id}  {m.distance_m:.3f} m  {_sources(m.sources)}  {agreement}".rstrip()
        out.append(Line(head, WARN if warn else TEXT))
        xyz = " ".join(signed(v, 3) for v in (x, y, z))
        rpy = " ".join(signed(v, 1) for v in (roll, pitch, yaw))
        out.append(Line(f"   xyz {xyz} m", DETAIL))
        out.append(Line(f"   rpy {rpy} deg", DETAIL))
    published = {m.id for m in result.markers}
    seen: dict[int, list[str]] = {}
    for stream, dets in (("color", result.color), ("ir", result.ir)):
        for d in dets:
            if d.id not in published:
                seen.setdefault(d.id, []).append(stream)
    for mid in sorted(seen):
        out.append(Line(f"#{mid}  detected ({_sources(tuple(seen[mid]))}), not published", WARN))
    if not out:
        out.append(Line("no markers", DETAIL))
    return out


def pair_lines(result: PairResult, index: int, t0_ns: int) -> list[Line]:
    """The pair's place (its index in the recording, seq, seconds since the first pair),
    the projector's state and whether IR was searched, then ``marker_lines``."""
    pair = result.pair
    head = f"pair {index} | seq {pair.seq} | +{(pair.stamp_ns - t0_ns) / 1e9:.3f} s"
    lit = pair.emitter_on
    if lit is not None:
        head += " | emitter on" if lit else " | emitter off"
    lines = [Line(head)]
    if result.ir_skipped:
        lines.append(Line("IR detection skipped", WARN))
    return lines + marker_lines(result)


def more_lines(n: int) -> str:
    """The note for lines a panel could not show: ``12 more lines`` (lines, not markers:
    a published marker takes three)."""
    return f"{n} more line{'' if n == 1 else 's'}"


def text_panel(
    lines: list[Line], width: int, height: int, font_scale: float | None = None, pad: int = 8
) -> Image:
    """``lines`` drawn top-down on a dark block.

    Without ``font_scale``, the largest of 0.55 down to ``font_for(height)`` at which
    every line fits. Lines that still do not fit are counted in a last
    ``... N more lines`` line, and a line too wide is cut at the block's edge.
    """
    if font_scale is None:
        smallest = font_for(height)
        font_scale = smallest
        for scale in np.arange(0.55, smallest, -0.05):
            _, h, depth = text_size("Ag", float(scale))
            widest = max(text_size(line.text, float(scale))[0] for line in lines) if lines else 0
            if pad + len(lines) * (h + depth + 4) <= height and widest + 2 * pad <= width:
                font_scale = float(scale)
                break
    panel = np.empty((height, width, 3), np.uint8)
    panel[:] = BACKGROUND
    _, h, depth = text_size("Ag", font_scale)
    step = h + depth + 4
    fits = max(0, (height - pad) // step)
    shown = lines if len(lines) <= fits else lines[: max(0, fits - 1)]
    y = pad + h
    for line in shown:
        put_text(panel, line.text, (pad, y), font_scale, line.colour, shadow=False)
        y += step
    if len(shown) < len(lines) and fits > 0:
        put_text(
            panel,
            f"... {more_lines(len(lines) - len(shown))}",
            (pad, y),
            font_scale,
            WARN,
            shadow=False,
        )
    return panel
