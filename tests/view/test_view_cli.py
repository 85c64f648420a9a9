"""``retrocam view`` run as a user runs it: on a recording written here and on fakes/,
what it writes, and one line for every input it cannot use."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from retrocam.backends.realsense import RealSenseCamera
from retrocam.view.sheet import GAP, row_height
from tests.backends.realsense_device import SoftwareD435, read_pairs
from tests.bags import kinect2_bag
from tests.conftest import FAKES, synthetic_pairs, write_recording
from tests.test_cli import assert_one_line_error, retrocam


def _frames(path: Path) -> tuple[int, tuple[int, int], float]:
    cap = cv2.VideoCapture(str(path))
    try:
        n, size = 0, (0, 0)
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            n, size = n + 1, (frame.shape[1], frame.shape[0])
        return n, size, float(cap.get(cv2.CAP_PROP_FPS))
    finally:
        cap.release()


def test_a_written_recording_gives_a_sheet_and_a_video(tmp_path: Path) -> None:
    """Six rendered D435 pairs at 30 fps: six rows (under the 16 a sheet holds), a row
    per pair, and six video frames at 30 fps."""
    rec = write_recording(tmp_path / "six.mcap", synthetic_pairs("d435", 6))
    proc = retrocam("view", str(rec), "--video", "six.mp4", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0] == "six-sheet.png: 6 rows of 6 pairs, every pair"
    assert lines[1].startswith("six.mp4 (6 frames, 30.0 fps)")
    sheet = cv2.imread(str(tmp_path / "six-sheet.png"))
    assert sheet is not None
    rows = 6 * (row_height((1280, 720), 480) + GAP)
    assert 0 < sheet.shape[0] - rows < 200  # six rows and a header
    n, size, fps = _frames(tmp_path / "six.mp4")
    assert (n, fps) == (6, pytest.approx(30.0, rel=1e-3))
    assert size[0] == 960 + 954


def test_a_kinect2_bridge_bag_with_16_bit_ir(tmp_path: Path) -> None:
    """A foreign bag (ROS 1, compressed colour, 16-bit IR): what replay reads, view draws."""
    bag = kinect2_bag(tmp_path / "k2.bag", synthetic_pairs("kinect2", 3), compressed=True)
    proc = retrocam("view", str(bag), "--video", "k2.mp4", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0] == "k2-sheet.png: 3 rows of 3 pairs, every pair"
    assert _frames(tmp_path / "k2.mp4")[0] == 3


def test_a_realsense_sdk_recording_with_lit_frames_skipped(tmp_path: Path) -> None:
    """An rs.recorder file of an interleaved projector: played through the SDK as replay
    plays it; the lit IR frames are skipped and shown from the raw image (the pictures
    are checked in test_sheet.py; here, that the command gets through them all)."""
    path = tmp_path / "rec.db3"
    sw = SoftwareD435()
    cam = RealSenseCamera("front", device=sw.device, emitter="interleaved", record_to=path)
    with cam.open():
        read_pairs(cam, 6, sw)
    proc = retrocam("view", str(path), "--video", "rec.mp4", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    head = proc.stdout.splitlines()[0]
    assert head.startswith("rec-sheet.png: ") and "every pair" in head
    frames = _frames(tmp_path / "rec.mp4")[0]
    assert frames >= 6 and f"{frames} rows of {frames} pairs" in head


def test_the_kinect_fake_every_third_pair(tmp_path: Path) -> None:
    out = tmp_path / "k.png"
    proc = retrocam(
        "view", str(FAKES / "kinect2.mcap"), "-o", str(out), "--every", "3", "--rows", "4"
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines() == [f"{out}: 4 rows of 10 pairs, every 3rd pair"]
    sheet = cv2.imread(str(out))
    assert sheet is not None and sheet.shape[0] > 4 * row_height((1920, 1080), 480)
    # A directory as -o: the default name in it.
    proc = retrocam("view", str(FAKES / "kinect2.mcap"), "-o", str(tmp_path), "--every", "5")
    assert proc.stdout.startswith(f"{tmp_path / 'kinect2-sheet.png'}: 2 rows of 10 pairs")


def test_the_d435_fake_with_more_pairs_than_rows(tmp_path: Path) -> None:
    """16 pairs, at most 5 rows: every 4th pair (0, 4, 8, 12), and every pair in the video."""
    proc = retrocam(
        "view",
        str(FAKES / "d435.mcap"),
        "-o",
        "d.png",
        "--rows",
        "5",
        "--video",
        "d.avi",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0] == "d.png: 4 rows of 16 pairs, every 4th pair"
    assert _frames(tmp_path / "d.avi")[:1] == (16,)


def test_a_recording_without_markers_says_so(tmp_path: Path) -> None:
    blank = [
        dataclasses.replace(
            p,
            color=dataclasses.replace(p.color, image=np.full_like(p.color.image, 128)),
            ir=dataclasses.replace(p.ir, image=np.full_like(p.ir.image, 60)),
        )
        for p in synthetic_pairs("d435", 4)
    ]
    rec = write_recording(tmp_path / "none.mcap", blank)
    proc = retrocam("view", str(rec), "-o", "none.png", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == (
        "none.png: 4 rows of 4 pairs, every pair; no markers detected in 4 pairs"
    )
    assert cv2.imread(str(tmp_path / "none.png")) is not None


def test_a_config_file_gives_the_markers(tmp_path: Path) -> None:
    """With -c, the markers come from the file: a dictionary without markers 7 and 23
    finds nothing in the fake."""
    cfg = tmp_path / "c.yaml"
    cfg.write_text(
        "cameras: {x: {backend: replay, source: nowhere.mcap}}\n"
        "markers: {dictionary: DICT_6X6_250, size_m: 0.15}\n"
    )
    proc = retrocam(
        "view", str(FAKES / "kinect2.mcap"), "-c", str(cfg), "-o", "c.png", cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    assert "no markers detected in 10 pairs" in proc.stdout


@pytest.mark.parametrize(
    ("args", "status", "text"),
    [
        (["missing.mcap"], 1, "missing.mcap: no such recording"),
        (["junk.mcap"], 1, "junk.mcap: nothing readable (damaged at byte 8"),
        (["REC", "-o", "nodir/x.png"], 2, "-o nodir/x.png: no such directory 'nodir'"),
        (["REC", "-o", "file.txt/x.png"], 2, "no such directory 'file.txt'"),
        (["REC", "--video", "."], 2, "unknown video type '(no extension)'"),
        (["REC", "--video", "d.mp4"], 2, "--video d.mp4: is a directory"),
        (["REC", "-o", "sheet.jpg"], 2, "the sheet is a PNG; name it .png"),
        (["REC", "--video", "v.mkv"], 2, "unknown video type '.mkv'; use .mp4, .avi"),
        (["REC", "--video", "nodir/v.mp4"], 2, "--video nodir/v.mp4: no such directory"),
        (["REC", "-c", "nothere.yaml"], 2, "nothere.yaml: no such configuration file"),
    ],
)
def test_bad_inputs_cost_one_line(tmp_path: Path, args: list[str], status: int, text: str) -> None:
    (tmp_path / "junk.mcap").write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 8)
    (tmp_path / "file.txt").write_text("a file, not a directory\n")
    (tmp_path / "d.mp4").mkdir()
    before = set(tmp_path.iterdir())
    argv = [str(FAKES / "kinect2.mcap") if a == "REC" else a for a in args]
    proc = retrocam("view", *argv, cwd=tmp_path)
    assert_one_line_error(proc, status, text)
    assert set(tmp_path.iterdir()) == before  # nothing written


@pytest.mark.parametrize(
    ("args", "text"),
    [
        (["--every", "0"], "argument --every: expected at least 1, got '0'"),
        (["--every", "x"], "argument --every: expected a whole number"),
        (["--rows", "1000"], "argument --rows: expected 2 to 48, got '1000'"),
        (["--tile-width", "10"], "argument --tile-width: expected 160 to 1920"),
        (["--rows", "0"], "argument --rows: expected 2 to 48, got '0'"),
        (["--rows", "-3"], "argument --rows: expected 2 to 48, got '-3'"),
        (["--every", "1e9"], "argument --every: expected a whole number, got '1e9'"),
    ],
)
def test_numbers_are_refused_before_the_recording_is_read(
    tmp_path: Path, args: list[str], text: str
) -> None:
    proc = retrocam("view", str(FAKES / "kinect2.mcap"), *args, cwd=tmp_path)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and text in proc.stderr
    assert not list(tmp_path.iterdir())
