"""`retrocam eval`: counting on a recording whose detections are known, distance sources,
the reduced grid, and the plots."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from retrocam.errors import ConfigError
from retrocam.evaluation.distance import load_csv, parse_source
from retrocam.evaluation.grid import GridSpec, run_grid
from retrocam.evaluation.plots import COLORS, plot_probability
from retrocam.evaluation.probability import FrameOutcome, bin_outcomes
from retrocam.evaluation.report import findings, write_report
from retrocam.frames import Frame, FramePair
from retrocam.geometry import Transform
from retrocam.sim.experiment import Setup, render_pair
from tests.conftest import write_recording

SETUP = Setup("d435", "paper", "daylight", emitter=False)
DISTANCES = [0.55, 0.6, 1.05, 1.1, 1.55, 1.6]


def blank(frame: Frame) -> Frame:
    """The frame with the marker painted out (the camera saw nothing)."""
    grey = np.full_like(frame.image, 90)
    return replace(frame, image=grey)


@pytest.fixture(scope="module")
def known(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Six pairs; colour painted out in pairs 1 and 3, IR painted out in pair 2."""
    pairs: list[FramePair] = []
    for i, d in enumerate(DISTANCES):
        p = render_pair(SETUP, d, i)
        if i in (1, 3):
            p = replace(p, color=blank(p.color))
        if i == 2:
            p = replace(p, ir=blank(p.ir))
        pairs.append(replace(p, camera_name="sim", seq=i))
    path = tmp_path_factory.mktemp("eval") / "known.mcap"
    scene = {"dictionary": "DICT_4X4_50", "sizes_m": {"7": 0.15}}
    return write_recording(path, pairs, scene=scene)


def run_eval(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "retrocam", "eval", *args],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def test_counts_follow_the_papers_definitions(known: Path) -> None:
    out = run_eval(str(known), "--bin", "0.5", "--max", "2.0", "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    bins = {(b["lo"], b["hi"]): b for b in doc["bins"]}
    assert list(bins) == [(0.5, 1.0), (1.0, 1.5), (1.5, 2.0)]
    got = {
        k: (b["captured"], b["rgb"]["detected"], b["ir"]["detected"], b["fused"]["detected"])
        for k, b in bins.items()
    }
    assert got == {(0.5, 1.0): (2, 1, 2, 2), (1.0, 1.5): (2, 1, 1, 2), (1.5, 2.0): (2, 2, 2, 2)}
    assert bins[(1.0, 1.5)]["rgb"]["p"] == 0.5 and bins[(1.0, 1.5)]["fused"]["p"] == 1.0
    # Pose errors against the ground truth, per stream and bin.
    err = doc["pose_error"]
    assert {e["lo"] for e in err["rgb"]} == {0.5, 1.0, 1.5}
    # The rail's tilt-30 marker faces the camera squarely, where a planar marker's rotation
    # is least constrained (IPPE's two solutions meet): translation within 1% of distance,
    # rotation within 6 degrees out to 2 m.
    assert all(e["translation_pct"] < 1.0 and e["rotation_deg"] < 6.0 for e in err["fused"])
    # Fused against the better stream: only pairs 0, 4 and 5 have both streams.
    fvb = doc["fusion_vs_better"]
    assert fvb["n"] == 3 and set(fvb["rms_m"]) == {"rgb", "ir", "fused"}
    assert 0 <= fvb["worse_than_both"] <= fvb["worse_than_better"] <= 3


def test_distances_from_a_csv_log(known: Path, tmp_path: Path) -> None:
    from retrocam.backends.replay import ReplayCamera

    with ReplayCamera("r", source=known, speed=0) as cam:
        stamps = [p.stamp_ns for p in cam.pairs()]
    log = tmp_path / "rail.csv"
    # A laser scanner's log in seconds: distances shifted by +0.5 m, and the last frame
    # after the log ends (so it has no distance).
    rows = ["timestamp,distance"] + [
        f"{t / 1e9:.9f},{d + 0.5:.4f}" for t, d in zip(stamps[:-1], DISTANCES[:-1], strict=True)
    ]
    log.write_text("\n".join(rows) + "\n")
    t, d = load_csv(log)
    assert t[0] == pytest.approx(stamps[0], abs=1000) and d[0] == pytest.approx(1.05)
    out = run_eval(str(known), "--bin", "0.5", "--max", "2.5", "--distance", f"csv:{log}", "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["frames_outside"] == 1
    assert [(b["lo"], b["captured"]) for b in doc["bins"]] == [(1.0, 2), (1.5, 2), (2.0, 1)]
    with pytest.raises(ConfigError, match="csv:FILE"):
        parse_source("laser")
    bad = tmp_path / "bad.csv"
    bad.write_text("t,d\n1,2\nthree,4\n")
    with pytest.raises(ConfigError, match="bad.csv:3"):
        load_csv(bad)


def test_estimated_distances_interpolate_between_detections(known: Path) -> None:
    out = run_eval(str(known), "--bin", "0.5", "--max", "2.0", "--distance", "estimated", "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert sum(b["captured"] for b in doc["bins"]) == 6 - doc["frames_outside"]


def test_the_plot_is_written_in_the_papers_colours(known: Path, tmp_path: Path) -> None:
    plot = tmp_path / "p.png"
    out = run_eval(
        str(known),
        "--bin",
        "0.5",
        "--max",
        "2.0",
        "--plot",
        str(plot),
        "--csv",
        str(tmp_path / "p.csv"),
    )
    assert out.returncode == 0, out.stderr
    img = cv2.imread(str(plot))
    assert img is not None and img.shape[0] > 200 and img.shape[1] > 300
    for name in ("rgb", "ir", "fused"):
        bgr = np.array([int(COLORS[name][i : i + 2], 16) for i in (5, 3, 1)])
        close = np.all(np.abs(img.astype(int) - bgr) < 30, axis=2)
        assert close.sum() > 50, name  # each stream's line is drawn
    assert (
        (tmp_path / "p.csv")
        .read_text()
        .splitlines()[0]
        .startswith("lo_m,hi_m,captured,rgb_detected")
    )


def test_the_grid_runs_at_reduced_size_and_reports(tmp_path: Path) -> None:
    spec = GridSpec(
        cameras=("d435",),
        materials=("paper", "retro1"),
        lights=("daylight", "room"),
        tilts=(0.0, 30.0),
        bin_m=0.6,
        max_m=1.8,
        frames_per_bin=1,
    )
    result = run_grid(spec)
    # 2 materials x 2 lights at 30 degrees, plus the tilt 0 run: 5 configurations.
    assert len(result.docs) == 5
    files = write_report(result, tmp_path / "grid")
    names = sorted(f.name for f in files)
    assert names == [
        "fusion_vs_better.png",
        "grid_d435.png",
        "report.md",
        "results.json",
        "tilt_d435.png",
    ]
    report = (tmp_path / "grid" / "report.md").read_text()
    assert "## Findings of the paper, checked" in report and "## Pose accuracy" in report
    assert "## Fused pose against the better single stream" in report
    texts = {t: ok for t, ok, _ in findings(result)}
    assert texts["The fused probability is never below the better single stream"] is True
    # D435 paper in daylight: both streams detect on most of the rail (3 frames, one per
    # bin), so frames are compared, at most one per rendered frame; the report shows n.
    fvb = result.doc("d435", "paper", "daylight")["fusion_vs_better"]  # type: ignore[index]
    n = fvb["n"]
    assert 1 <= n <= 3
    # The ratio is the fused RMS over the better stream's (the RMS are rounded to the
    # micrometre, a few parts in 1000 of these millimetre errors), and the counts are
    # of frames.
    rms = fvb["rms_m"]
    better = min(("rgb", "ir"), key=lambda s: rms[s])
    assert fvb["better"] == better
    assert fvb["ratio"] == pytest.approx(rms["fused"] / rms[better], rel=5e-3)
    assert 0 <= fvb["worse_than_both"] <= fvb["worse_than_better"] <= n
    assert f"| d435 paper daylight tilt 30 | {n} |" in report
    saved = json.loads((tmp_path / "grid" / "results.json").read_text())
    assert all("fusion_vs_better" in c["bins"] for c in saved)
    for f in files:
        assert f.stat().st_size > 1000


def test_the_grid_report_is_the_same_byte_for_byte_when_rerun(tmp_path: Path) -> None:
    # docs/paper-grid is regenerated by one command; a rerun of unchanged code must
    # reproduce it exactly (report, json and plots), so its diff shows only real changes.
    spec = GridSpec(
        cameras=("kinect2",),
        materials=("retro2",),
        lights=("daylight",),
        tilts=(30.0,),
        bin_m=0.5,
        max_m=1.5,
        frames_per_bin=1,
    )
    runs = [write_report(run_grid(spec), tmp_path / name) for name in ("a", "b")]
    assert [f.name for f in runs[0]] == [f.name for f in runs[1]]
    for a, b in zip(*runs, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name


def _at(x: float) -> Transform:
    return Transform(t=np.array([x, 0.0, 1.0]))


def test_fused_against_the_better_stream_counts_only_frames_where_both_detected() -> None:
    truth = _at(0.0)
    both = {"rgb": True, "ir": True, "fused": True}
    # Translation errors (m) of rgb, ir, fused in four frames where both streams detected.
    errs = [(0.010, 0.020, 0.005), (0.010, 0.020, 0.030), (0.020, 0.010, 0.015), (0.0, 0.0, 0.0)]
    outcomes = [
        FrameOutcome(i, 1.05, both, {"rgb": _at(c), "ir": _at(r), "fused": _at(f)}, truth)
        for i, (c, r, f) in enumerate(errs)
    ]
    # A colour-only frame with a large error, which must not count.
    only_rgb = {"rgb": True, "ir": False, "fused": True}
    outcomes.append(FrameOutcome(9, 1.05, only_rgb, {"rgb": _at(1.0), "fused": _at(1.0)}, truth))
    f = bin_outcomes(outcomes, 0.5, 2.0)["fusion_vs_better"]
    assert f["n"] == 4
    rms = {
        k: float(np.sqrt(np.mean(np.square(v))))
        for k, v in zip(("rgb", "ir", "fused"), zip(*errs, strict=True), strict=True)
    }
    assert f["rms_m"]["rgb"] == pytest.approx(rms["rgb"], abs=1e-6)
    assert f["rms_m"]["fused"] == pytest.approx(rms["fused"], abs=1e-6)
    # RGB's RMS is sqrt(6e-4 / 4), IR's sqrt(9e-4 / 4): RGB is the better stream.
    assert f["better"] == "rgb"
    assert f["ratio"] == pytest.approx(rms["fused"] / rms["rgb"], abs=1e-3)
    # Frame 1 is worse than both; frames 1 and 2 are worse than the better of the two
    # (frame 3's errors are all zero: equal is not worse).
    assert f["worse_than_both"] == 1 and f["worse_than_better"] == 2
    # No frame with both streams: only n.
    assert bin_outcomes(outcomes[-1:], 0.5, 2.0)["fusion_vs_better"] == {"n": 0}


def test_a_missing_recording_is_one_clear_line(tmp_path: Path) -> None:
    out = run_eval(str(tmp_path / "nope.mcap"))
    assert (
        out.returncode != 0 and "no such recording" in out.stderr and "Traceback" not in out.stderr
    )


def test_simulate_writes_a_recording_with_ground_truth_along_the_rail(tmp_path: Path) -> None:
    path = tmp_path / "sim.mcap"
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "retrocam",
            "simulate",
            "--camera",
            "d435",
            "--material",
            "retro1",
            "--light",
            "room",
            "--tilt",
            "15",
            "--frames",
            "4",
            "--near",
            "0.5",
            "--far",
            "2.0",
            "-o",
            str(path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    from retrocam.backends.replay import ReplayCamera

    with ReplayCamera("r", source=path, speed=0) as cam:
        pairs = list(cam.pairs())
        scene = cam.scene_description()
    assert [round(p.truth[0].distance_m, 3) for p in pairs] == [0.5, 1.0, 1.5, 2.0]
    assert scene is not None and "retro1 room tilt 15" in scene["generator"]
    assert all(p.ir.metadata["emitter_on"] is True for p in pairs)


def test_plot_probability_api(tmp_path: Path) -> None:
    doc = {
        "max_m": 1.0,
        "bins": [
            {
                "lo": 0.0,
                "hi": 0.5,
                "captured": 1,
                "rgb": {"p": 1.0},
                "ir": {"p": 0.0},
                "fused": {"p": 1.0},
            }
        ],
    }
    assert plot_probability(doc, tmp_path / "x.svg").read_text().startswith("<?xml")


def test_every_marker_of_a_multi_marker_recording_counts_at_its_own_distance() -> None:
    # fakes/ hold marker 7 (moving 0.6-1.8 m) and marker 23 (standing at 1.05 m).
    from tests.conftest import FAKES

    out = run_eval(str(FAKES / "d435.mcap"), "--bin", "0.1", "--max", "2.0", "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert sum(b["captured"] for b in doc["bins"]) == 2 * 16  # two markers in 16 pairs
    standing = next(b for b in doc["bins"] if b["lo"] == 1.0)
    assert standing["captured"] >= 16  # marker 23 is in this bin in every pair
    only7 = json.loads(run_eval(str(FAKES / "d435.mcap"), "--id", "7", "--json").stdout)
    assert sum(b["captured"] for b in only7["bins"]) == 16


def test_the_evaluation_detects_every_frame_on_its_own() -> None:
    """Whatever the daemon's default search, the evaluation's detector keeps no state from
    one frame to the next (no regions of interest): a frame's detection probability must
    not depend on the frames replayed before it."""
    from retrocam.config import MarkersConfig
    from retrocam.evaluation.run import processor

    proc = processor(MarkersConfig())
    assert proc.search_config.mode == "full"
    assert proc.search is None
