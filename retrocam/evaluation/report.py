"""The grid's report: figures, and a markdown report that checks the paper's findings.

``write_report`` turns a ``GridResult`` (grid.py) into the figures, ``results.json``
and ``report.md``, which checks the paper's qualitative findings against the
measured numbers, saying where they hold and where not.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ..sim.experiment import (
    KINECT_NOISE_COUNTS,
    KINECT_NOISE_FRACTION,
    KINECT_SCALE,
)
from ..sim.lighting import lighting
from ..sim.materials import BLACK_IR, material
from .grid import MATERIALS, GridResult, to_json
from .plots import plot_fusion_ratio, plot_grid, plot_tilts
from .probability import STREAMS, farthest, overall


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
        rest = max(far[m] for m in MATERIALS if m != "retro1")
        # A tie is no evidence either way: both reach the same bin (often the rail's end).
        farthest_ok: bool | None = None if far["retro1"] == rest else far["retro1"] > rest
        ties = [m for m in MATERIALS if m != "retro1" and far[m] == far["retro1"]]
        tie = (
            f" (tied with {', '.join(ties)} at {far['retro1']:.1f} m"
            + (", the end of the rail)" if far["retro1"] >= result.spec.max_m - 1e-9 else ")")
            if ties
            else ""
        )
        out.append(
            (
                "Kinect IR detects Retro 1 farthest",
                farthest_ok,
                "farthest bin with p >= 0.5: "
                + ", ".join(f"{m} {far[m]:.1f} m" for m in MATERIALS)
                + tie,
            )
        )
        out.append(
            (
                "Kinect IR detects Retro 2 worst",
                ovs["retro2"] <= min(ovs.values()) and ovs["retro2"] < max(ovs.values()),
                "overall p " + ", ".join(f"{m} {_fmt(ovs[m])}" for m in MATERIALS),
            )
        )
    else:
        out.append(("Kinect IR detects Retro 1 farthest", None, ""))
        out.append(("Kinect IR detects Retro 2 worst", None, ""))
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
            f"smallest fused - max(RGB, IR) over all bins: {worst:+.2f} (holds by definition: "
            "a frame counts as fused when either stream detects)",
        )
    )
    return out


def _all_bins(doc: dict[str, Any], stream: str, p: float) -> bool:
    return bool(doc["bins"]) and all(b[stream]["p"] == p for b in doc["bins"])


def finding_notes(result: GridResult) -> list[str]:
    """Why the findings that the simulation does not show come out as they do (the model's limits).

    Each note is written only when the numbers it explains are in the run.
    """
    spec = result.spec
    notes: list[str] = []
    ks = {m: result.doc("kinect2", m, "daylight") for m in MATERIALS}
    if all(ks.values()):
        far = {m: farthest(d, "ir") for m, d in ks.items() if d}
        if far["retro1"] == far["paper"]:
            paper = KINECT_SCALE * material("paper").ir_diffuse / spec.max_m**2
            black = KINECT_SCALE * BLACK_IR / spec.max_m**2
            notes.append(
                "*Retro 1 farthest (Kinect IR):* the model's time-of-flight amplitude falls "
                "with distance squared but does not run out on the rail: at "
                f"{spec.max_m:g} m paper white still reads about {paper:.0f} counts against "
                f"{black:.0f} for the black bits, above the sensor's noise "
                f"({KINECT_NOISE_COUNTS:g} counts + {100 * KINECT_NOISE_FRACTION:g}%), so "
                "paper and Retro 1 both reach the rail's end and the rail is too short to rank "
                "them. Retro 1's advantage in the paper lies beyond it or in effects the model "
                "leaves out (multipath, the amplitude's real noise floor)."
            )
        r2 = ks["retro2"]
        if r2 is not None and _all_bins(r2, "ir", 0.0):
            notes.append(
                "*Retro 2 on the Kinect, p = 0.00 at every distance:* in the model 30% of "
                "Retro 2's white area, the one-module quiet zone included, carries blotches "
                "about a third of a module across where retroreflection fails. Beside the "
                "retroreflecting foil they are as dark as the black bits, and the background "
                "3 m away is dark too (the Kinect sees only its own emitter), so blotches that "
                "span the quiet zone join the black border to the background: the detector "
                "finds the outline of the white frame but never the black square inside it. "
                "The blotch pattern is fixed on the marker and the same in every frame, so "
                "nothing varies along the rail to let a frame through; the blotches' share "
                "and size are representative, not measured."
            )
    dd = {m: result.doc("d435", m, "daylight") for m in ("retro1", "retro2")}
    if all(d is not None and _all_bins(d, "ir", 0.0) for d in dd.values()):
        diffuse = {m: material(m).ir_diffuse for m in MATERIALS}
        notes.append(
            "*D435 IR on foil, p = 0.00 at every distance in daylight:* in near IR both foils "
            f"are darker diffusely ({diffuse['retro1']:.2f} and {diffuse['retro2']:.2f}) than "
            f"paper ({diffuse['paper']:.2f}), so under ambient "
            "light their white bits hardly stand out from the black ones, while the projector's "
            "dots, retroreflected straight back, saturate. The white bits become a sparse field "
            "of saturated dots whose bloom reaches the black bits. The dot pattern is fixed in "
            "the image (no parallax, no speckle), so this holds at every distance and frame."
        )
    room = result.doc("d435", "paper", "room")
    if room is not None and overall(room)["ir"] > 0:
        seen = [b for b in room["bins"] if b["ir"]["p"] > 0]
        p_room = overall(room)["ir"]
        verdict = (
            "which exceeds the report's 10% bound for 'fails'"
            if p_room > 0.1
            else "within the report's 10% bound for 'fails', but not zero"
        )
        notes.append(
            "*Underexposed room, D435 IR:* it fails on paper only as long as the projector's "
            "dots saturate the white bits and bloom into the black ones; the dots fall with "
            "distance squared, and the D435 IR detects paper again from "
            f"{min(b['lo'] for b in seen):.1f} m on ({len(seen)} of {len(room['bins'])} bins "
            f"with p > 0, overall p {_fmt(p_room)}), {verdict}. In the model the room's "
            f"ambient IR alone ({lighting('room').ir:g} of daylight's "
            f"{lighting('daylight').ir:g}, at most 8x gain) leaves paper white at a dim but "
            "usable contrast once the dots stop saturating; the paper's camera may have had "
            "less ambient IR or a higher dot density."
        )
    tilt_docs = {
        (cam, t): result.doc(cam, spec.tilt_material, spec.tilt_light, t)
        for cam in spec.cameras
        for t in spec.tilts
    }
    if tilt_docs and all(d is not None for d in tilt_docs.values()):
        flat = all(
            len({overall(tilt_docs[(cam, t)] or {})["ir"] for t in spec.tilts}) == 1
            for cam in spec.cameras
        )
        if flat:
            mat = material(spec.tilt_material)
            factors = ", ".join(
                f"{t:g} deg: {mat.retro(30.0 - t, 0.5) / mat.retro_gain:.2f}" for t in spec.tilts
            )
            notes.append(
                "*Tilt:* the tilts 0, 15 and 30 degrees put the light at 30, 15 and 0 degrees "
                f"of entrance, all inside {spec.tilt_material}'s acceptance "
                f"({mat.acceptance_deg:g} deg); its retroreflection falls to "
                f"({factors}) of its peak, which moves no configuration across the detector's "
                "threshold: the Kinect's IR stays far above it at every tilt, the D435's fails "
                "at every tilt for the dot pattern's reason above. The model has no other tilt "
                "effect (no specular glare, no foil texture), so it cannot show the paper's "
                "preference for 30 degrees."
            )
    return notes


def _med(err: dict[str, list[dict[str, Any]]], stream: str, key: str) -> str:
    vals = sorted(e[key] for e in err[stream])
    return f"{vals[len(vals) // 2]:.2f}" if vals else "-"


def pose_accuracy(result: GridResult) -> list[str]:
    """Markdown rows of the median pose error per configuration (medians of per-bin medians)."""
    rows = []
    for setup, doc in result.docs.items():
        err = doc["pose_error"]
        cols = [_med(err, st, k) for k in ("translation_pct", "rotation_deg") for st in STREAMS]
        rows.append(f"| {setup.label()} | " + " | ".join(cols) + " |")
    return rows


def _mm(x: float) -> str:
    return f"{1000 * x:.1f}"


def fusion_rows(result: GridResult) -> list[str]:
    """Markdown rows: fused against the better single stream, per configuration."""
    rows = []
    for setup, doc in result.docs.items():
        f = doc["fusion_vs_better"]
        n = f["n"]
        if n == 0:
            rows.append(f"| {setup.label()} | 0 | - | - | - | - | - | - |")
            continue
        rms = f["rms_m"]
        ratio = f["ratio"]
        rows.append(
            f"| {setup.label()} | {n} | {_mm(rms['rgb'])} | {_mm(rms['ir'])} | "
            f"{_mm(rms['fused'])} | {'-' if ratio is None else f'{ratio:.2f}'} "
            f"({'RGB' if f['better'] == 'rgb' else 'IR'}) | "
            f"{f['worse_than_better']} ({100 * f['worse_than_better'] / n:.0f}%) | "
            f"{f['worse_than_both']} ({100 * f['worse_than_both'] / n:.0f}%) |"
        )
    return rows


def fusion_totals(result: GridResult) -> tuple[int, int, int, int]:
    """Frames compared, configurations with frames, configurations with ratio <= 1, frames worse than both."""
    frames = configs = beats = worse = 0
    for doc in result.docs.values():
        f = doc["fusion_vs_better"]
        if f["n"]:
            frames += f["n"]
            configs += 1
            beats += f["ratio"] is not None and f["ratio"] <= 1.0
            worse += f["worse_than_both"]
    return frames, configs, beats, worse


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
    ratio_rows = [
        (s.label(), d["fusion_vs_better"].get("ratio"), d["fusion_vs_better"]["n"])
        for s, d in result.docs.items()
    ]
    if ratio_rows:
        files.append(
            plot_fusion_ratio(
                ratio_rows,
                out_dir / "fusion_vs_better.png",
                "fused translation RMS relative to the better stream",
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
    notes = finding_notes(result)
    if notes:
        lines += [
            "",
            "Where the simulation does not show a finding, or shows it all or nothing:",
            "",
        ]
        lines += [f"- {n}" for n in notes]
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
    frames, configs, beats, worse = fusion_totals(result)
    lines += [
        "",
        "## Pose accuracy",
        "",
        "Median over bins of the per-bin median errors against ground truth, over every frame",
        "where the stream detected the marker.",
        "",
        "| configuration | RGB t (% of distance) | IR t (%) | fused t (%) "
        "| RGB rot (deg) | IR rot (deg) | fused rot (deg) |",
        "|---|---|---|---|---|---|---|",
        *pose_accuracy(result),
        "",
        "## Fused pose against the better single stream",
        "",
        "Only over the frames where both streams detected the marker (n per configuration):",
        "elsewhere the fused pose is the one stream's pose. Translation error against ground",
        "truth, RMS over those frames in mm. Ratio = fused RMS / the smaller of the RGB and IR",
        "RMS (in brackets: which stream that is); below 1 fusion beats the better stream.",
        "'Worse than better' counts frames whose fused error exceeds the smaller of that frame's",
        "two single-stream errors, 'worse than both' frames whose fused error exceeds both.",
        "",
        "| configuration | n | RGB RMS (mm) | IR RMS (mm) | fused RMS (mm) | fused / better "
        "| worse than better | worse than both |",
        "|---|---|---|---|---|---|---|---|",
        *fusion_rows(result),
        "",
        f"Fused RMS was at most the better stream's in {beats} of the {configs} configurations "
        f"where both streams detected; {worse} of {frames} such frames had a fused pose worse "
        "than both streams' (fusion_vs_better.png).",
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
        "- A stream's bias is not in its covariance. Where one stream's corners are biased",
        "  (IR's small, low-resolution marker), weighting the streams by their covariances",
        "  cannot remove it, and the fused pose can be worse than the better stream alone:",
        "  the table of the fused pose against the better stream shows where.",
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
