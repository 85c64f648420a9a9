"""``retrocam replay --search roi`` and ``--opencv-threads``, run as a user runs them.

The search in regions of interest must give the whole-image search's results on
the stored D435 clip: the same markers in every pair, and poses equal to within
what the crops and tracking in place change. A crop's OpenCV corners agree with
the whole image's to 1e-3 px (tests/test_search.py), and the edges refinement
then runs on the full image; a marker tracked in place is refined from its
predicted corners instead, which lands within 0.05 px of where OpenCV's corners
lead (tests/test_track.py).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from tests.conftest import FAKES, REPO


def _replay(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "retrocam", "replay", str(FAKES / "d435.mcap"), "--json", *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
        check=False,
    )


def _markers(proc: subprocess.CompletedProcess[str]) -> list[dict[int, Any]]:
    assert proc.returncode == 0, proc.stderr
    return [{m["id"]: m for m in json.loads(line)["markers"]} for line in proc.stdout.splitlines()]


def test_roi_replays_the_clip_as_full_does() -> None:
    full = _markers(_replay("--search", "full"))
    roi = _markers(_replay("--search", "roi", "--opencv-threads", "1"))
    assert len(full) == len(roi) == 16
    for a, b in zip(full, roi, strict=True):
        assert a.keys() == b.keys() and a
        for i in a:
            # 1 mm. The clip's still 10 cm marker (23, 1.05 m) is tracked in place from its
            # fourth pair: 0.05 px of a corner on its 37 px IR side is 1.4 mm of depth.
            # Measured: 0.48 mm at most, and its fused poses nearer the truth than the
            # whole-image search's (0.441 against 0.449 mm RMS over the 16 pairs).
            np.testing.assert_allclose(a[i]["t"], b[i]["t"], atol=1e-3)
            assert sorted(a[i]["sources"]) == sorted(b[i]["sources"])


def test_opencv_threads_out_of_range_is_one_line() -> None:
    proc = _replay("--opencv-threads", "0")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "--opencv-threads: must be from 1 to 64, or default" in proc.stderr


def test_opencv_threads_default_is_opencvs_own_pool() -> None:
    from retrocam.cli.main import build_parser
    from retrocam.cli.replay_cmd import _tuned
    from retrocam.config import parse_config

    config = parse_config({"cameras": {"a": {"backend": "synthetic"}}}, "t", Path("."))
    assert config.pipeline.opencv_threads == 1  # the default
    args = build_parser().parse_args(["replay", "x.mcap", "--opencv-threads", "default"])
    assert _tuned(config, args).pipeline.opencv_threads is None
