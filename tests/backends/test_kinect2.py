"""The ``kinect2`` backend against the real OpenNI2 runtime (Debian's libopenni2-0).

OpenNI2 itself is real throughout: library discovery and start-up, driver
enumeration, the Dummy device's colour stream, ``openni2.Recorder`` and
``.oni`` files. The Kinect's IR stream, which no OpenNI2 device here has, comes
from ``FakeOniStream`` (``kinect2_device.py``), shaped like an OpenNI2 stream;
everything above that boundary is the real backend.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from retrocam.backends.kinect2 import Kinect2Camera, runtime
from retrocam.backends.kinect2.calibration import TYPICAL_IR, load_pose
from retrocam.camera_model import CameraModel
from retrocam.detector_config import MarkersConfig
from retrocam.errors import (
    BackendUnavailableError,
    ConfigError,
    DeviceLostError,
    UnsupportedError,
)
from retrocam.usb_probe import find_cameras, kinect_problems
from tests.backends.kinect2_device import FakeOniStream, kinect_pair, write_iai_calibration
from tests.conftest import assert_fused_close_to_truth, fusing_processor
from tests.usb_backend import DescriptorBackend, FakeUsbDevice

MARKERS = MarkersConfig(sizes_m={23: 0.10})
REPO_ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def calib_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Render the stand-ins' frames up front (about 1 s each), so that rendering inside a
    # stream never looks like a silent driver to the tests with short lost_after_s.
    for n in range(4):
        kinect_pair(n)
    return write_iai_calibration(tmp_path_factory.mktemp("kinect2") / "calib", kinect_pair(0))


def fake_kinect(calib: Path, **options: object) -> Kinect2Camera:
    """A camera on OpenNI2's Dummy device whose two streams are Kinect stand-ins."""
    streams = {
        "color": options.pop("color_stream", None) or FakeOniStream("color"),
        "ir": options.pop("ir_stream", None) or FakeOniStream("ir"),
    }
    return Kinect2Camera("kinect", uri="Dummy", calibration=calib, streams=streams, **options)


def read(cam: Kinect2Camera, n: int) -> list:
    return [cam.read(timeout=3.0) for _ in range(n)]


# -- the runtime ---------------------------------------------------------------------------


def test_openni2_starts_from_debians_multiarch_directory() -> None:
    rt = runtime.start()
    assert rt.library.name in runtime.LIBRARY_NAMES
    assert "libDummyDevice.so.0" in rt.drivers
    assert rt.version.startswith("2.")
    assert runtime.enumerate_uris() == []  # no Kinect here


def test_search_order_is_option_then_environment_then_system(tmp_path: Path) -> None:
    dirs = runtime.search_dirs(tmp_path / "mine", {"OPENNI2_REDIST": "/opt/x/Redist"})
    assert dirs[:2] == [tmp_path / "mine", Path("/opt/x/Redist")]
    assert any(str(d).endswith("-linux-gnu") for d in dirs)
    assert runtime.find_library([tmp_path]) is None


def test_a_missing_openni2_says_what_to_install(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(runtime, "_state", {})
    monkeypatch.setattr(runtime, "search_dirs", lambda explicit=None: [tmp_path])
    with pytest.raises(BackendUnavailableError, match="apt install libopenni2-0"):
        runtime.start()


def test_without_the_freenect2_driver_opening_says_how_to_get_it() -> None:
    with pytest.raises(BackendUnavailableError, match="BUILD_OPENNI2_DRIVER=ON"):
        Kinect2Camera("kinect").open()


def test_with_the_driver_but_no_kinect_the_error_lists_what_openni2_sees(tmp_path: Path) -> None:
    # A private OpenNI2 directory: Debian's library and drivers, plus a file with the
    # freenect2 driver's name (OpenNI2 skips a driver it cannot load). OpenNI2 is
    # process-wide, so this runs in its own interpreter.
    rt = runtime.start()
    (tmp_path / "OpenNI2" / "Drivers").mkdir(parents=True)
    (tmp_path / "libOpenNI2.so").symlink_to(rt.library)
    for name in rt.drivers:
        (tmp_path / "OpenNI2" / "Drivers" / name).symlink_to(rt.drivers_dir / name)
    (tmp_path / "OpenNI2" / "Drivers" / "libfreenect2-openni2.so.0").write_bytes(b"")
    code = (
        "from retrocam.backends.kinect2 import Kinect2Camera\n"
        "from retrocam.errors import DeviceNotFoundError\n"
        f"cam = Kinect2Camera('k', openni2_path={str(tmp_path)!r}, serial='012345678912')\n"
        "try:\n    cam.open()\nexcept DeviceNotFoundError as e:\n    print(e)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert "no Kinect V2 with serial 012345678912 found; OpenNI2 enumerates: nothing" in out.stdout


# -- the Dummy device: OpenNI2's real stream path ------------------------------------------


def test_dummy_colour_frames_pair_with_a_kinect_ir_stream(tmp_path: Path) -> None:
    colour = CameraModel.pinhole(320, 240, 300.0)
    colour.save_opencv_yaml(tmp_path / "dummy_color.yaml")
    cam = Kinect2Camera(
        "kinect",
        uri="Dummy",
        color="320x240@30",
        color_calibration=tmp_path / "dummy_color.yaml",
        streams={"ir": FakeOniStream("ir", pace=True)},
        pair_clock="host",  # the Dummy's clock and the stand-in's are unrelated
    )
    with cam:
        pairs = read(cam, 5)
        assert cam.info.connection == "Dummy"
    for p in pairs:
        assert p.color.image.shape == (240, 320, 3) and p.color.image.dtype == np.uint8
        assert p.ir.image.shape == (424, 512) and p.ir.image.dtype == np.uint16
    stamps = [p.color.stamp_ns for p in pairs]
    assert stamps == sorted(stamps) and len(set(stamps)) == 5


def test_a_mode_the_device_lacks_lists_the_modes_it_has() -> None:
    with pytest.raises(
        UnsupportedError,
        match=r"colour mode 1920x1080@30 RGB888 is not available; the device offers: 320x240@30 RGB888",
    ):
        Kinect2Camera("kinect", uri="Dummy").open()
    with pytest.raises(UnsupportedError, match="has no IR stream"):
        Kinect2Camera("kinect", uri="Dummy", color="320x240@30").open()


# OpenNI2's file player runs its own threads; a crash inside it must not take the test
# session down, so the .oni scenarios run in interpreters of their own and report JSON.
RECORD_ONI = """
import json, sys
from openni import openni2
from retrocam.backends.kinect2 import runtime
runtime.start()
path, frames = sys.argv[1], int(sys.argv[2])
dev = openni2.Device(b"Dummy")
colour = dev.create_color_stream()
rec = openni2.Recorder(path.encode())
rec.attach(colour)
colour.start()
rec.start()
for _ in range(frames):
    colour.read_frame()
rec.stop()
colour.stop()
rec.close()
colour.close()
# No device is closed: after a Recorder had been attached, Debian's OpenNI2 2.2.0.33
# crashed in oniDeviceClose (the Dummy's or the player's) in about 1 run in 13, and in
# its shutdown (seen with every order of closing tried). The recording is complete once
# the recorder is closed, so the process ends by os._exit, which closes nothing.
played = runtime.open_file(__import__("pathlib").Path(path))
stream = played.create_color_stream()
out = {"is_file": bool(played.is_file()), "frames": stream.get_number_of_frames()}
print(json.dumps(out), flush=True)
import os
os._exit(0)
"""

PLAY_ONI = """
import json, sys, time
from pathlib import Path
from retrocam.backends.kinect2 import Kinect2Camera
from retrocam.camera_model import CameraModel
from retrocam.errors import RetrocamError, FrameTimeoutError
from tests.backends.kinect2_device import FakeOniStream
path, calib = Path(sys.argv[1]), Path(sys.argv[2])
out = {}
try:
    Kinect2Camera("rec", file=path).open()
except RetrocamError as exc:
    out["without_ir"] = f"{type(exc).__name__}: {exc}"
CameraModel.pinhole(320, 240, 300.0).save_opencv_yaml(calib)
cam = Kinect2Camera("rec", file=path, color_calibration=calib, lost_after_s=0.5,
                    streams={"ir": FakeOniStream("ir", frames=4, pace=False)})
t0 = time.monotonic()
with cam:
    for _ in range(100):
        try:
            cam.read(timeout=0.3)
        except FrameTimeoutError:
            continue
        except RetrocamError as exc:
            out["read"] = f"{type(exc).__name__}: {exc}"
            break
out["seconds"] = time.monotonic() - t0
print(json.dumps(out))
"""


def run_script(code: str, *args: str) -> dict[str, object]:
    out = subprocess.run(
        [sys.executable, "-c", code, *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        cwd=REPO_ROOT,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def test_an_oni_recording_is_written_and_opened(tmp_path: Path) -> None:
    path = tmp_path / "dummy.oni"
    got = run_script(RECORD_ONI, str(path), "8")
    assert got == {"is_file": True, "frames": 8}
    assert path.stat().st_size > 8 * 320 * 240 * 3


def test_a_recording_without_ir_is_refused_and_one_that_delivers_nothing_ends_in_bounded_time(
    tmp_path: Path,
) -> None:
    # A Dummy recording has no IR, which the camera names instead of streaming half a pair.
    # Debian's OpenNI2 2.2.0.33 opens .oni files but its player delivered no frames here at
    # any speed; the backend must then fail clearly and in bounded time, not hang.
    path = tmp_path / "d.oni"
    run_script(RECORD_ONI, str(path), "4")
    got = run_script(PLAY_ONI, str(path), str(tmp_path / "c.yaml"))
    assert "UnsupportedError" in str(got["without_ir"]) and "has no IR stream" in str(
        got["without_ir"]
    )
    assert "DeviceLostError" in str(got["read"]) and "no colour frames from the recording" in str(
        got["read"]
    )
    # The first frame gets FIRST_FRAME_GRACE_S (5 s); then the error, never a hang.
    assert float(str(got["seconds"])) < 8.0


# -- Kinect stand-ins: everything above the stream ------------------------------------------


DAEMON_STOPS = """
import json, sys, threading, time
from pathlib import Path
from retrocam.backends.kinect2 import Kinect2Camera
from retrocam.config import parse_config
from retrocam.daemon import Daemon
from tests.backends.kinect2_device import FakeOniStream
calib = Path(sys.argv[1])
streams = {"color": FakeOniStream("color"), "ir": FakeOniStream("ir")}
cam = Kinect2Camera("k", uri="Dummy", calibration=calib, streams=streams)
entry = {"backend": "kinect2", "calibration": str(calib)}
cfg = parse_config({"cameras": {"k": entry}, "outputs": [{"jsonl": "/dev/null"}]}, "t", Path.cwd())
daemon = Daemon(cfg, cameras={"k": cam})
t = threading.Thread(target=daemon.run, daemon=True)
t.start()
deadline = time.monotonic() + 30
while time.monotonic() < deadline and (
    "k" not in daemon.runners or daemon.statistics("k").processed < 5
):
    time.sleep(0.05)
processed = daemon.statistics("k").processed
daemon.request_stop()
t.join(10)
print(json.dumps({"processed": processed, "stopped": not t.is_alive()}), flush=True)
"""


def test_a_daemon_that_ran_a_kinect_exits_cleanly(calib_dir: Path) -> None:
    """The process ends with status 0 after a clean stop: openni's exit hook, which
    crashed in Debian's OpenNI2 (``oniShutdown``, SIGSEGV) after every such run, is
    taken off when OpenNI2 starts (``runtime.start``)."""
    got = run_script(DAEMON_STOPS, str(calib_dir))  # asserts the exit status
    assert got["stopped"] is True
    assert int(got["processed"]) >= 5  # type: ignore[call-overload]


def test_calibration_comes_from_iai_kinect2_files(calib_dir: Path) -> None:
    truth = kinect_pair(0)
    with fake_kinect(calib_dir) as cam:
        pair = cam.read(timeout=5.0)
        cal = cam.calibration
    assert cal is not None and not cal.approximate
    assert pair.color.model.almost_equal(truth.color.model, atol=1e-9)
    assert pair.ir.model.almost_equal(truth.ir.model, atol=1e-9)
    assert pair.T_color_ir.almost_equal(truth.T_color_ir, atol_m=1e-12, atol_rad=1e-9)
    assert load_pose(calib_dir / "calib_pose.yaml").almost_equal(
        truth.T_color_ir, atol_m=1e-12, atol_rad=1e-9
    )


def test_a_per_serial_calibration_directory_is_searched(tmp_path: Path) -> None:
    write_iai_calibration(tmp_path / "data" / "012345678912", kinect_pair(0))
    write_iai_calibration(tmp_path / "data" / "999999999999", kinect_pair(0))
    with fake_kinect(tmp_path / "data", serial="012345678912") as cam:
        cam.read(timeout=5.0)
        assert cam.calibration is not None
        assert "012345678912" in cam.calibration.sources["ir"]
    with pytest.raises(
        ConfigError, match="no calibration for serial 111 .*012345678912, 999999999999"
    ):
        fake_kinect(tmp_path / "data", serial="111").open()


def test_without_calibration_typical_values_are_used_with_a_warning(
    caplog: pytest.LogCaptureFixture,
) -> None:
    cam = Kinect2Camera(
        "kinect", uri="Dummy", streams={"color": FakeOniStream("color"), "ir": FakeOniStream("ir")}
    )
    with caplog.at_level(logging.WARNING), cam:
        pair = cam.read(timeout=5.0)
    assert pair.ir.model.almost_equal(TYPICAL_IR)
    assert "poses are approximate" in caplog.text


def test_a_calibration_of_another_aspect_ratio_is_refused(tmp_path: Path) -> None:
    CameraModel.pinhole(640, 480, 500.0).save_opencv_yaml(tmp_path / "c.yaml")
    with pytest.raises(
        ConfigError, match="colour calibration is 640x480 but the stream is 1920x1080"
    ):
        Kinect2Camera(
            "k",
            uri="Dummy",
            color_calibration=tmp_path / "c.yaml",
            streams={"color": FakeOniStream("color"), "ir": FakeOniStream("ir")},
        ).open()


def test_pairs_are_matched_by_timestamp_with_skew_and_drops(calib_dir: Path) -> None:
    # IR 4 ms after colour, and the driver loses colour frames 3 and 4 and IR frame 7.
    cam = fake_kinect(
        calib_dir,
        color_stream=FakeOniStream("color", drop={3, 4}),
        ir_stream=FakeOniStream("ir", offset_us=4000, drop={7}),
    )
    with cam:
        pairs = read(cam, 8)
        stats = cam.stats
    assert all(p.skew_ns == -4_000_000 for p in pairs)
    assert all(p.color.seq == p.ir.seq for p in pairs)
    seqs = [p.color.seq for p in pairs]
    assert not {3, 4, 7} & set(seqs)
    assert stats.unpaired_ir >= 2 and stats.unpaired_color >= 1
    gaps = np.diff([p.stamp_ns for p in pairs])
    assert gaps.min() >= 33_369_000 - 1


def test_a_mirroring_driver_is_undone(calib_dir: Path) -> None:
    straight = kinect_pair(0).ir.image
    for fixed in (False, True):
        cam = fake_kinect(
            calib_dir,
            ir_stream=FakeOniStream("ir", mirrored=True, mirror_fixed=fixed),
            color_stream=FakeOniStream("color", mirrored=True, mirror_fixed=fixed),
        )
        with cam:
            pair = cam.read(timeout=5.0)
            assert cam.mirrored == {"color": fixed, "ir": fixed}
        assert np.array_equal(pair.ir.image, kinect_pair(pair.ir.seq).ir.image)
        assert np.array_equal(pair.color.image, kinect_pair(pair.color.seq).color.image)
        assert pair.color.image.flags.c_contiguous and pair.ir.image.flags.c_contiguous
    assert not np.array_equal(straight, straight[:, ::-1])


def test_colour_only_detection_reads_is_delivered_as_grey(calib_dir: Path) -> None:
    # No output takes colour (color_format auto): RGB888 goes straight to grey, the very
    # grey detection takes of the BGR image (also when the driver mirrors and it is
    # flipped back); an output that takes colour, or bgr asked for, gets BGR.
    for mirrored in (False, True):
        stream = FakeOniStream("color", mirrored=mirrored, mirror_fixed=False)
        cam = fake_kinect(calib_dir, color_stream=stream)
        cam.color_wanted = False
        with cam:
            pair = cam.read(timeout=5.0)
        bgr = kinect_pair(pair.color.seq).color.image
        assert pair.color.image.ndim == 2 and pair.color.metadata["decoded_grey"] is True
        assert np.array_equal(pair.color.image, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))
    for options, wanted in (({}, True), ({"color_format": "bgr"}, False)):
        cam = fake_kinect(calib_dir, **options)
        cam.color_wanted = wanted
        with cam:
            pair = cam.read(timeout=5.0)
        assert np.array_equal(pair.color.image, kinect_pair(pair.color.seq).color.image)
        assert "decoded_grey" not in pair.color.metadata
    cam = fake_kinect(calib_dir, color_format="grey")
    with cam:
        assert cam.read(timeout=5.0).color.image.ndim == 2


def test_detection_on_grey_kinect_colour_matches_the_truth(calib_dir: Path) -> None:
    proc = fusing_processor(MARKERS)
    cam = fake_kinect(calib_dir)
    cam.color_wanted = False
    with cam:
        pairs = read(cam, 3)
    for pair in pairs:
        assert pair.color.image.ndim == 2
        assert_fused_close_to_truth(
            proc.process(pair), kinect_pair(pair.color.seq).truth, 0.015, 2.0
        )


def test_detection_and_fusion_on_kinect_pairs_match_the_truth(calib_dir: Path) -> None:
    # Colour carries the fused pose; 1.5% of distance and 2 degrees cover the Kinect's
    # IR error (0.7-2.9% out to 2.5 m, README "Accuracy") entering with its small weight.
    proc = fusing_processor(MARKERS)
    with fake_kinect(calib_dir) as cam:
        pairs = read(cam, 3)
    for pair in pairs:
        assert_fused_close_to_truth(
            proc.process(pair), kinect_pair(pair.color.seq).truth, 0.015, 2.0
        )
    # Saturated retroreflective bits (65535 at short range) are covered by
    # test_ir_preprocess.py::test_kinect_ir_markers_are_found_from_saturation_to_far.


def test_a_stalled_driver_is_lost_within_bounded_time_and_reopens(calib_dir: Path) -> None:
    ir = FakeOniStream("ir", stall_after=3)
    cam = fake_kinect(calib_dir, ir_stream=ir, lost_after_s=0.5)
    with cam:
        read(cam, 2)
        t0 = time.monotonic()
        with pytest.raises(DeviceLostError, match="no IR frames from the Kinect for"):
            read_until_lost(cam)
        # Colour keeps coming; the silent IR stream alone is noticed after lost_after_s
        # (0.5 s), plus the frames still queued and slack for a loaded machine.
        assert time.monotonic() - t0 < 2.5
    ir.stall_after = None
    with cam:
        assert cam.read(timeout=5.0).ir.image.shape == (424, 512)


def test_a_failing_driver_is_lost_at_once(calib_dir: Path) -> None:
    cam = fake_kinect(calib_dir, ir_stream=FakeOniStream("ir", fail_after=4))
    with cam:
        read(cam, 2)
        with pytest.raises(DeviceLostError, match="USB transfer failed"):
            read_until_lost(cam)


def read_until_lost(cam: Kinect2Camera) -> None:
    """Read until something other than a timeout happens."""
    from retrocam.errors import FrameTimeoutError

    for _ in range(100):
        try:
            cam.read(timeout=0.3)
        except FrameTimeoutError:
            continue


# -- USB -----------------------------------------------------------------------------------


def _sysfs(tmp_path: Path, bus: int, pci_vendor: int) -> Path:
    pci = tmp_path / "devices" / "pci0000:00" / "0000:00:14.0"
    (pci / f"usb{bus}").mkdir(parents=True)
    (pci / "vendor").write_text(f"0x{pci_vendor:04x}\n")
    links = tmp_path / "bus" / "usb" / "devices"
    links.mkdir(parents=True)
    (links / f"usb{bus}").symlink_to(pci / f"usb{bus}")
    return tmp_path


def test_a_kinect_on_usb2_or_asmedia_is_reported(tmp_path: Path) -> None:
    usb2 = DescriptorBackend([FakeUsbDevice(0x045E, 0x02D8, bus=1, port_numbers=(3,), speed=3)])
    assert find_cameras(usb2)[0].model == "Kinect V2"
    problems = kinect_problems(usb2, _sysfs(tmp_path / "a", 1, 0x8086))
    assert problems == ["the Kinect V2 at USB 1-3 runs at high speed: it needs a USB 3 port"]
    asmedia = DescriptorBackend(
        [FakeUsbDevice(0x045E, 0x02D8, bus=4, port_numbers=(2, 1), speed=4)]
    )
    problems = kinect_problems(asmedia, _sysfs(tmp_path / "b", 4, 0x1B21))
    assert len(problems) == 1 and "ASMedia" in problems[0] and "USB 4-2.1" in problems[0]
    good = DescriptorBackend([FakeUsbDevice(0x045E, 0x02D8, bus=2, speed=4)])
    assert kinect_problems(good, _sysfs(tmp_path / "c", 2, 0x8086)) == []


def test_backends_command_says_why_a_kinect_cannot_be_opened() -> None:
    rt = runtime.start()
    reason = Kinect2Camera.unavailable_reason()
    if rt.has_freenect2:
        assert reason is None
    else:
        assert (
            reason is not None
            and str(rt.drivers_dir) in reason
            and "BUILD_OPENNI2_DRIVER" in reason
        )
    out = subprocess.run(
        [sys.executable, "-m", "retrocam", "backends", "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    import json

    statuses = {s["name"]: s for s in map(json.loads, out.stdout.splitlines())}
    assert statuses["kinect2"]["available"] is (reason is None)
    assert statuses["realsense"]["available"] is True


def test_a_kinect_records_to_retrocams_format_and_replays_exactly(
    calib_dir: Path, tmp_path: Path
) -> None:
    from retrocam.backends.replay import ReplayCamera
    from retrocam.recording import RecordingWriter, WriterOptions

    path = tmp_path / "kinect.mcap"
    with fake_kinect(calib_dir) as cam:
        pairs = read(cam, 3)
    with RecordingWriter(path, WriterOptions.preset("png")) as w:
        for p in pairs:
            w.write_pair(p)
    with ReplayCamera("r", source=path, speed=0) as replay:
        back = list(replay.pairs())
    assert len(back) == 3
    for a, b in zip(pairs, back, strict=True):
        assert b.ir.image.dtype == np.uint16 and np.array_equal(a.ir.image, b.ir.image)
        assert np.array_equal(a.color.image, b.color.image)
        assert b.ir.model.almost_equal(a.ir.model, atol=1e-9)
        assert b.T_color_ir.almost_equal(a.T_color_ir, atol_m=1e-9, atol_rad=1e-9)
        assert b.skew_ns == a.skew_ns


def test_the_kinect2_backend_meets_the_camera_contract(calib_dir: Path) -> None:
    from tests.backends.test_conformance import check_contract

    cam = Kinect2Camera(
        "conf",
        uri="Dummy",
        calibration=calib_dir,
        streams={"color": FakeOniStream("color"), "ir": FakeOniStream("ir")},
    )
    check_contract(cam)
