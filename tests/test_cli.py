"""The command line, run as a user runs it: exit codes, one-line errors, output."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.conftest import FAKES, REPO


def retrocam(
    *args: str, cwd: Path | None = None, timeout: float = 120
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "retrocam", *args],
        capture_output=True,
        text=True,
        cwd=cwd or REPO,
        timeout=timeout,
        check=False,
    )


def assert_one_line_error(proc: subprocess.CompletedProcess[str], status: int, text: str) -> None:
    assert proc.returncode == status, proc.stderr
    assert "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("retrocam: error:")]
    assert len(errors) == 1, proc.stderr
    assert text in errors[0]


def test_run_default_replays_the_fakes(tmp_path: Path) -> None:
    proc = retrocam("run", cwd=tmp_path)  # from anywhere: the default finds the checkout's fakes/
    assert proc.returncode == 0, proc.stderr
    lines = [json.loads(line) for line in proc.stdout.splitlines()]
    by_camera: dict[str, list[int]] = {}
    for obj in lines:
        by_camera.setdefault(obj["camera"], []).append(obj["seq"])
    assert by_camera == {"d435": list(range(16)), "kinect2": list(range(10))}
    assert all({m["id"] for m in obj["markers"]} == {7, 23} for obj in lines)
    assert "Traceback" not in proc.stderr


def test_run_with_a_bad_config(tmp_path: Path) -> None:
    bad = tmp_path / "robot.yaml"
    bad.write_text("cameras:\n  front:\n    backend: replay\n    source: x.mcap\n    speed: fast\n")
    assert_one_line_error(
        retrocam("run", "-c", str(bad)), 2, "cameras.front.speed: expected a number, got 'fast'"
    )
    assert_one_line_error(
        retrocam("run", "-c", str(tmp_path / "none.yaml")), 2, "no such configuration file"
    )


def test_run_with_a_missing_recording(tmp_path: Path) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text("cameras: {a: {backend: replay, source: missing.mcap}}\n")
    proc = retrocam("run", "-c", str(cfg))
    assert proc.returncode == 1
    assert "camera a: cannot open:" in proc.stderr
    assert "no such recording" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_replay_text_and_json() -> None:
    text = retrocam("replay", str(FAKES / "d435.mcap"))
    assert text.returncode == 0, text.stderr
    assert len(text.stdout.splitlines()) == 16
    assert "#7 rgb+ir" in text.stdout
    js = retrocam("replay", str(FAKES / "kinect2.mcap"), "--json")
    assert [json.loads(x)["seq"] for x in js.stdout.splitlines()] == list(range(10))


@pytest.mark.parametrize(
    ("args", "status", "text"),
    [
        (["replay", "missing.mcap"], 1, "no such recording"),
        (["replay", "pyproject.toml"], 1, "not a readable recording"),
        (
            ["replay", str(FAKES / "d435.mcap"), "--dictionary", "DICT_9X9"],
            2,
            "unknown ArUco dictionary",
        ),
        (["replay", str(FAKES / "d435.mcap"), "--size", "-1"], 2, "--size: must be greater than 0"),
        (["record", "--camera", "nonsense", "-o", "/tmp/x.mcap"], 2, "expected BACKEND:TARGET"),
        (
            ["record", "--camera", "synthetic:d435?fps=abc", "-o", "/tmp/x.mcap"],
            2,
            "fps: expected a number",
        ),
        (["detect", "missing.png"], 1, "missing.png: cannot read this image"),
        (
            ["detect", "pyproject.toml", "--dictionary", "nope"],
            2,
            "unknown ArUco dictionary 'nope'",
        ),
        (["detect", "x.png", "--size", "0.1"], 2, "--camera-info and --size go together"),
    ],
)
def test_user_errors_are_one_line(args: list[str], status: int, text: str) -> None:
    assert_one_line_error(retrocam(*args), status, text)


def test_record_then_replay(tmp_path: Path) -> None:
    out = tmp_path / "clip.mcap"
    rec = retrocam(
        "record",
        "--camera",
        "synthetic:d435?frames=3&speed=0",
        "--compression",
        "png",
        "-o",
        str(out),
    )
    assert rec.returncode == 0, rec.stderr
    assert out.is_file()
    js = retrocam("replay", str(out), "--json")
    assert len(js.stdout.splitlines()) == 3
    again = retrocam("record", "--camera", "synthetic:d435?frames=1&speed=0", "-o", str(out))
    assert_one_line_error(again, 1, "exists already")


def test_record_a_camera_from_a_config(tmp_path: Path) -> None:
    out = tmp_path / "front"
    proc = retrocam(
        "record",
        "-c",
        str(REPO / "examples" / "synthetic.yaml"),
        "--camera",
        "front",
        "--frames",
        "2",
        "-o",
        str(out),
    )
    assert proc.returncode == 0, proc.stderr
    assert (out / "metadata.yaml").is_file()  # a rosbag2 directory, as ros2 bag writes


def test_detect_images(tmp_path: Path) -> None:
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    img = np.full((480, 640), 255, np.uint8)
    img[140:340, 220:420] = cv2.aruco.generateImageMarker(d, 11, 200)
    path = tmp_path / "m.png"
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    info = tmp_path / "cam.yaml"
    fs = cv2.FileStorage(str(info), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.zeros((1, 5)))
    fs.release()
    proc = retrocam("detect", str(path), "--json")
    obj = json.loads(proc.stdout)
    assert obj["image"] == str(path)
    (marker,) = obj["markers"]
    assert marker["id"] == 11
    assert np.allclose(
        marker["corners"], [[220, 140], [420, 140], [420, 340], [220, 340]], atol=1.0
    )
    assert "t" not in marker
    posed = json.loads(
        retrocam("detect", str(path), "--json", "--camera-info", str(info), "--size", "0.1").stdout
    )
    # 200 px for 0.1 m at f = 500 px: 0.25 m away, on the optical axis.
    assert np.allclose(posed["markers"][0]["t"], [0.0, 0.0, 0.25], atol=0.003)
    text = retrocam("detect", str(path))
    assert "#11 at (319" in text.stdout


def test_backends_lists_every_backend() -> None:
    proc = retrocam("backends", "--json")
    rows = {json.loads(x)["name"]: json.loads(x) for x in proc.stdout.splitlines()}
    assert rows["replay"]["available"]
    assert rows["synthetic"]["available"]


def test_a_closed_pipe_is_not_a_crash() -> None:
    proc = subprocess.run(
        f"{sys.executable} -m retrocam replay {FAKES / 'd435.mcap'} --json | head -n 1",
        shell=True,
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
        check=False,
    )
    assert len(proc.stdout.splitlines()) == 1
    assert "Traceback" not in proc.stderr


def test_a_full_disk_is_one_clear_error_and_a_non_zero_exit(tmp_path: Path) -> None:
    # /dev/full fails every write with ENOSPC, as a full disk does.
    cfg = tmp_path / "c.yaml"
    cfg.write_text(
        f"cameras: {{a: {{backend: replay, source: {FAKES / 'd435.mcap'}, speed: 0}}}}\n"
        "outputs: [{jsonl: /dev/full}]\n"
    )
    proc = retrocam("run", "-c", str(cfg))
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("ERROR")]
    assert any("No space left on device" in line for line in errors), proc.stderr
    assert any("writes failed" in line for line in errors)


@pytest.mark.parametrize(
    ("args", "text"),
    [
        (["detect", "x.png", "--size", "inf"], "argument --size: expected a finite number"),
        (["detect", "x.png", "--size", "1e300"], "argument --size: expected metres in (0, 10]"),
        (["record", "--camera", "synthetic:d435", "-o", "x.mcap", "--duration", "nan"], "finite"),
        (["record", "--camera", "synthetic:d435", "-o", "x.mcap", "--duration", "-1"], "> 0"),
        (["record", "--camera", "synthetic:d435", "-o", "x.mcap", "--frames", "0"], "at least 1"),
        (["emitter", "front", "on", "--timeout", "nan"], "argument --timeout: expected a finite"),
        (["status", "--timeout", "-2"], "argument --timeout: expected seconds > 0"),
    ],
)
def test_numbers_that_parse_but_mean_nothing_are_refused_before_the_command_starts(
    tmp_path: Path, args: list[str], text: str
) -> None:
    proc = retrocam(*args, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and text in proc.stderr
    assert not list(tmp_path.iterdir())  # nothing was written


@pytest.mark.parametrize(
    ("calibration", "text"),
    [
        ("image_width: .inf\n", "not a camera calibration file"),
        ("%YAML:1.0\ncamera_matrix: !!opencv-matrix\n  rows: 3\n  cols: [3\n", "not a camera"),
        (None, "focal lengths must be 1..1e+06 px"),
    ],
)
def test_a_calibration_that_cannot_be_used_is_one_line(
    tmp_path: Path, calibration: str | None, text: str
) -> None:
    import cv2
    import numpy as np

    from retrocam.camera_model import CameraModel

    image = tmp_path / "x.png"
    cv2.imwrite(str(image), np.full((48, 64), 255, np.uint8))
    info = tmp_path / "cam.yaml"
    if calibration is None:  # valid in form, absurd in value: fx = 1e-300
        good = CameraModel.pinhole(64, 48, 50.0).to_ros_yaml()
        info.write_text(good.replace("- 50.0", "- 1.0e-300", 1))
    else:
        base = CameraModel.pinhole(64, 48, 50.0).to_ros_yaml()
        info.write_text(calibration if calibration.startswith("%") else base + calibration)
    proc = retrocam("detect", str(image), "--camera-info", str(info), "--size", "0.1")
    assert_one_line_error(proc, 2, text)


def test_an_image_over_the_pixel_limit_is_refused_plainly(tmp_path: Path) -> None:
    import cv2
    import numpy as np

    big = tmp_path / "big.png"
    cv2.imwrite(str(big), np.zeros((9000, 9000), np.uint8))  # 81 MP, over the 80 MP limit
    assert_one_line_error(retrocam("detect", str(big)), 1, "larger than 80 megapixels")
