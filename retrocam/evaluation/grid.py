"""The paper's whole experiment in simulation: cameras x materials x lighting, and the tilt sweep.

``run_grid`` renders each configuration along the rail (``frames_per_bin``
frames at distances spread evenly over every bin from ``near_m`` to
``max_m``), detects and fuses, and bins the outcomes. ``write_report`` writes
the figures and a markdown report that checks the paper's qualitative
findings against the measured numbers, saying where they hold and where not.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..detect import MarkersConfig
from ..sim.experiment import CameraName, Setup, render_pair
from .plots import plot_grid, plot_tilts
from .probability import STREAMS, bin_outcomes, farthest, overall
from .run import evaluate_pairs

CAMERAS: tuple[CameraName, ...] = ("kinect2", "d435")
MATERIALS = ("paper", "retro1", "retro2")
LIGHTS = ("daylight", "room")
TILTS = (0.0, 15.0, 30.0)


@dataclass(frozen=True)
class GridSpec:
    """How much of the grid to run, and how densely."""

    cameras: tuple[CameraName, ...] = CAMERAS
    materials: tuple[str, ...] = MATERIALS
    lights: tuple[str, ...] = LIGHTS
    tilts: tuple[float, ...] = TILTS
    tilt_material: str = "retro1"
    tilt_light: str = "daylight"
    bin_m: float = 0.1
    near_m: float = 0.3
    max_m: float = 2.5
    frames_per_bin: int = 3
    seed: int = 0

    def distances(self) -> list[float]:
        """Rail positions: ``frames_per_bin`` per bin, centred in equal slices of it."""
        out = []
        first = math.floor(self.near_m / self.bin_m + 1e-9)
        last = math.ceil(self.max_m / self.bin_m - 1e-9)
        for b in range(first, last):
            lo = b * self.bin_m
            for k in range(self.frames_per_bin):
                d = lo + (k + 0.5) * self.bin_m / self.frames_per_bin
                if self.near_m <= d < self.max_m:
                    out.append(round(d, 6))
        return out

    def setups(self) -> list[Setup]:
        """Every configuration: the material/lighting grid at 30 degrees, then the tilt sweep."""
        grid = [
            Setup(c, m, light, tilt_deg=30.0, seed=self.seed)
            for c in self.cameras
            for m in self.materials
            for light in self.lights
        ]
        sweep = [
            Setup(c, self.tilt_material, self.tilt_light, tilt_deg=t, seed=self.seed)
            for c in self.cameras
            for t in self.tilts
            if t != 30.0
            or self.tilt_material not in self.materials
            or self.tilt_light not in self.lights
        ]
        return grid + sweep


@dataclass
class GridResult:
    """Binned results per configuration."""

    spec: GridSpec
    docs: dict[Setup, dict[str, Any]] = field(default_factory=dict)

    def doc(self, camera: str, mat: str, light: str, tilt: float = 30.0) -> dict[str, Any] | None:
        for s, d in self.docs.items():
            if (s.camera, s.material, s.light, s.tilt_deg) == (camera, mat, light, tilt):
                return d
        return None


def run_grid(spec: GridSpec, progress: Callable[[int, int, str], None] | None = None) -> GridResult:
    """Render and evaluate every configuration of ``spec``."""
    result = GridResult(spec)
    distances = spec.distances()
    setups = spec.setups()
    total = len(setups) * len(distances)
    done = 0
    for setup in setups:
        markers = MarkersConfig(dictionary=setup.dictionary, size_m=setup.size_m)
        pairs = (render_pair(setup, d, i) for i, d in enumerate(distances))

        def tick(i: int, label: str = setup.label(), offset: int = done) -> None:
            if progress is not None:
                progress(offset + i, total, label)

        outcomes = evaluate_pairs(pairs, markers, setup.marker_id, tick)
        done += len(distances)
        result.docs[setup] = bin_outcomes(outcomes, spec.bin_m, spec.max_m)
    return result


def _fmt(x: float) -> str:
    return f"{x:.2f}"


def _finding(ok: bool | None) -> str:
    return "reproduced" if ok else ("not reproduced" if ok is not None else "not shown")


def findings(result: GridResult) -> list[tuple[str, bool | None, str]]:
    """The paper's qualitative findings, each with whether the simulation shows it and the numbers."""
    out: list[tuple[str, bool | None, str]] = []
    r = result

    def ov(cam: str, mat: str, light: str, stream: str, tilt: float = 30.0) -> float | None:
        d = r.doc(cam, mat, light, tilt)
        return overall(d)[stream] if d is not None else None

    rgb = [ov("kinect2", m, "daylight", "rgb") for m in MATERIALS]
    if None not in rgb:
        vals = [v for v in rgb if v is not None]
        spread = max(vals) - min(vals)
        out.append(
            (
                "Kinect RGB in daylight is independent of the material",
                spread <= 0.1,
                "overall p "
                + ", ".join(f"{m} {_fmt(v)}" for m, v in zip(MATERIALS, vals, strict=True))
                + f" (spread {_fmt(spread)})",
            )
        )
    else:
        out.append(("Kinect RGB in daylight is independent of the material", None, ""))
    docs = {m: r.doc("kinect2", m, "daylight") for m in MATERIALS}
    if all(docs.values()):
        far = {m: farthest(d, "ir") for m, d in docs.items() if d}
        ovs = {m: overall(d)["ir"] for m, d in docs.items() if d}
        ok = far["retro1"] >= max(far.values()) and ovs["retro2"] <= min(ovs.values())
        ties = [m for m in MATERIALS if m != "retro1" and far[m] == far["retro1"]]
        tie = (
            f" (tied with {', '.join(ties)} at {far['retro1']:.1f} m"
            + (", the end of the rail)" if far["retro1"] >= result.spec.max_m - 1e-9 else ")")
            if ties
            else ""
        )
        out.append(
            (
                "Kinect IR detects Retro 1 farthest and Retro 2 worst",
                ok,
                "farthest bin with p >= 0.5: "
                + ", ".join(f"{m} {far[m]:.1f} m" for m in MATERIALS)
                + tie
                + "; overall p "
                + ", ".join(f"{m} {_fmt(ovs[m])}" for m in MATERIALS),
            )
        )
    else:
        out.append(("Kinect IR detects Retro 1 farthest and Retro 2 worst", None, ""))
    d435 = {m: ov("d435", m, "daylight", "ir") for m in MATERIALS}
    if None not in d435.values():
        vals2 = {m: v for m, v in d435.items() if v is not None}
        ok = (
            vals2["paper"] > max(vals2["retro1"], vals2["retro2"])
            and max(vals2["retro1"], vals2["retro2"]) <= 0.3
        )
        out.append(
            (
                "D435 IR in daylight is best with paper and poor with both retro foils",
                ok,
                "overall p " + ", ".join(f"{m} {_fmt(v)}" for m, v in vals2.items()),
            )
        )
    else:
        out.append(
            ("D435 IR in daylight is best with paper and poor with both retro foils", None, "")
        )
    room_d435 = [ov("d435", m, "room", "ir") for m in MATERIALS]
    room_k = ov("kinect2", "retro1", "room", "ir")
    if None not in room_d435 and room_k is not None:
        vals3 = [v for v in room_d435 if v is not None]
        ok = max(vals3) <= 0.1 and room_k >= 0.5
        out.append(
            (
                "In the underexposed room the D435 IR fails while the Kinect IR still detects Retro 1",
                ok,
                "D435 IR overall p "
                + ", ".join(f"{m} {_fmt(v)}" for m, v in zip(MATERIALS, vals3, strict=True))
                + f"; Kinect IR Retro 1 {_fmt(room_k)}",
            )
        )
    else:
        out.append(
            (
                "In the underexposed room the D435 IR fails while the Kinect IR still detects Retro 1",
                None,
                "",
            )
        )
    # Tilt: judged on the IR stream (RGB detects at every tilt, which would make fused ties).
    tilt_texts: list[str] = []
    verdicts: list[bool | None] = []
    for cam in result.spec.cameras:
        vals4 = {
            t: ov(cam, result.spec.tilt_material, result.spec.tilt_light, "ir", t)
            for t in result.spec.tilts
        }
        if None in vals4.values() or 30.0 not in vals4:
            continue
        v = {t: x or 0.0 for t, x in vals4.items()}
        others = [x for t, x in v.items() if t != 30.0]
        if others and all(abs(x - v[30.0]) < 1e-9 for x in others):
            verdicts.append(None)
            note = " (all equal: the tilt makes no difference here)"
        else:
            verdicts.append(v[30.0] >= max(v.values()))
            note = ""
        tilt_texts.append(
            f"{cam} IR: " + ", ".join(f"{t:g} deg {_fmt(x)}" for t, x in v.items()) + note
        )
    if not verdicts or all(x is None for x in verdicts):
        tilt_verdict: bool | None = None
    else:
        tilt_verdict = all(x is not False for x in verdicts)
    out.append(("A 30 degree tilt is best", tilt_verdict, "; ".join(tilt_texts)))
    worst = 0.0
    for doc in r.docs.values():
        for b in doc["bins"]:
            worst = min(worst, b["fused"]["p"] - max(b["rgb"]["p"], b["ir"]["p"]))
    out.append(
        (
            "The fused probability is never below the better single stream",
            worst >= 0.0,
            f"smallest fused - max(RGB, IR) over all bins: {worst:+.2f}",
        )
    )
    return out


def _med(err: dict[str, list[dict[str, Any]]], stream: str, key: str) -> str:
    vals = sorted(e[key] for e in err[stream])
    return f"{vals[len(vals) // 2]:.2f}" if vals else "-"


def pose_accuracy(result: GridResult) -> tuple[list[str], int, int]:
    """Markdown rows of pose error per configuration, and how often fusion beat or matched the better stream."""
    rows = []
    not_worse = compared = 0
    for setup, doc in result.docs.items():
        err = doc["pose_error"]
        by_bin: dict[float, dict[str, dict[str, Any]]] = {}
        for s in STREAMS:
            for e in err[s]:
                by_bin.setdefault(e["lo"], {})[s] = e
        for _lo, streams in sorted(by_bin.items()):
            if {"rgb", "ir", "fused"} <= set(streams):
                compared += 1
                better = min(streams["rgb"]["translation_m"], streams["ir"]["translation_m"])
                # Equal within a millimetre counts as not worse (medians of a few frames).
                if streams["fused"]["translation_m"] <= better + 0.001:
                    not_worse += 1

        cols = [_med(err, st, k) for k in ("translation_pct", "rotation_deg") for st in STREAMS]
        rows.append(f"| {setup.label()} | " + " | ".join(cols) + " |")
    return rows, not_worse, compared


def to_json(result: GridResult) -> list[dict[str, Any]]:
    """The binned results, one entry per configuration (written next to the report)."""
    return [{"setup": asdict(s), "bins": d} for s, d in result.docs.items()]


def write_report(result: GridResult, out_dir: Path) -> list[Path]:
    """Figures (one per camera grid, one tilt figure) and ``report.md``; returns the files."""
    out_dir.mkdir(parents=True, exist_ok=True)
    spec = result.spec
    files: list[Path] = []
    for cam in spec.cameras:
        cells = {}
        for light in spec.lights:
            for mat in spec.materials:
                d = result.doc(cam, mat, light)
                if d is not None:
                    cells[(light, mat)] = d
        if cells:
            name = "kinect2" if cam == "kinect2" else "d435"
            files.append(
                plot_grid(
                    cells,
                    list(spec.lights),
                    list(spec.materials),
                    out_dir / f"grid_{name}.png",
                    f"{cam}: detection probability, tilt 30 deg (RGB green, IR black, fused red)",
                )
            )
    for cam in spec.cameras:
        tilts = {
            f"tilt {t:g} deg": d
            for t in spec.tilts
            if (d := result.doc(cam, spec.tilt_material, spec.tilt_light, t)) is not None
        }
        if tilts:
            files.append(
                plot_tilts(
                    tilts,
                    out_dir / f"tilt_{cam}.png",
                    f"{cam}, {spec.tilt_material}, {spec.tilt_light}: IR by tilt",
                    stream="ir",
                )
            )
    lines = [
        "# Detection probability vs distance: the paper's grid in simulation",
        "",
        f"Rail {spec.near_m:g}-{spec.max_m:g} m, {spec.bin_m:g} m bins, "
        f"{spec.frames_per_bin} frames per bin, 15 cm DICT_4X4_50 marker, camera pitched 30 deg.",
        "The simulator's models are described in retrocam/sim/ (materials, lighting, experiment).",
        "",
        "## Findings of the paper, checked",
        "",
        "| finding | simulation | numbers |",
        "|---|---|---|",
    ]
    for text, ok, numbers in findings(result):
        lines.append(f"| {text} | {_finding(ok)} | {numbers} |")
    lines += [
        "",
        "## Summary per configuration",
        "",
        "Overall detection probability, and the far edge of the farthest bin where p >= 0.5.",
        "",
        "| configuration | RGB | IR | fused | RGB far (m) | IR far (m) | fused far (m) |",
        "|---|---|---|---|---|---|---|",
    ]
    for setup, doc in result.docs.items():
        o = overall(doc)
        lines.append(
            f"| {setup.label()} | {_fmt(o['rgb'])} | {_fmt(o['ir'])} | {_fmt(o['fused'])} | "
            f"{farthest(doc, 'rgb'):.1f} | {farthest(doc, 'ir'):.1f} | {farthest(doc, 'fused'):.1f} |"
        )
    rows, not_worse, compared = pose_accuracy(result)
    lines += [
        "",
        "## Pose accuracy",
        "",
        "Median over bins of the per-bin median errors against ground truth.",
        "",
        "| configuration | RGB t (% of distance) | IR t (%) | fused t (%) "
        "| RGB rot (deg) | IR rot (deg) | fused rot (deg) |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"Fused translation error was no worse than the better single stream (within 1 mm) "
        f"in {not_worse} of {compared} bins where all three had poses.",
        "",
    ]
    lines += [
        "## What the simulation leaves out",
        "",
        "- Its images are deterministic up to sensor noise: no focus error, motion blur, foil",
        "  wrinkles, sensor non-uniformity or stray light. Each configuration therefore sits",
        "  clearly above or clearly below the detector's contrast threshold over most of the",
        "  rail, and probabilities come out near 0 or 1 where the paper measured gradual fall-off.",
        "- For the same reason a tilt only matters where it moves a configuration across that",
        "  threshold; within 2.5 m none of the tilt sweep does.",
        "- Fusion averages the streams by their expected variance, which does not remove a",
        "  stream's bias: IR corners of a small, low-resolution marker sit slightly inwards,",
        "  so IR distances run long and the fused pose can be a little worse than colour alone.",
        "",
    ]
    lines += ["## Per-bin numbers", ""]
    for setup, doc in result.docs.items():
        lines += [
            f"### {setup.label()}",
            "",
            "| bin (m) | frames | p RGB | p IR | p fused |",
            "|---|---|---|---|---|",
        ]
        for b in doc["bins"]:
            ps = " | ".join(f"{b[st]['p']:.2f}" for st in STREAMS)
            lines.append(f"| {b['lo']:.2f}-{b['hi']:.2f} | {b['captured']} | {ps} |")
        lines.append("")
    report = out_dir / "report.md"
    report.write_text("\n".join(lines))
    data = out_dir / "results.json"
    data.write_text(json.dumps(to_json(result), indent=1))
    files += [report, data]
    return files
