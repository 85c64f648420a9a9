"""The ``realsense`` backend through the real pyrealsense2 SDK, on a software D435.

The device is an ``rs.software_device`` (see ``realsense_device.py``, the only
stand-in: it plays the firmware). The SDK's sensors, profiles, options,
metadata, syncer, recorder and playback are all real, and the backend runs the
same code it runs against a D435 on USB.
"""

from __future__ import annotations

import logging
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pyrealsense2 as rs
import pytest

from retrocam.backends.capabilities import EmitterControl
from retrocam.backends.realsense import RealSenseCamera
from retrocam.backends.realsense import camera as camera_module
from retrocam.backends.realsense.calibration import camera_model
from retrocam.backends.registry import _missing_shared_library
from retrocam.cli.main import main
from retrocam.corners.aot import luma_kernel, read_only
from retrocam.detector_config import MarkersConfig
from retrocam.errors import (
    ConfigError,
    DeviceLostError,
    DeviceNotFoundError,
    EndOfStreamError,
    FrameTimeoutError,
    RecordingError,
    UnsupportedError,
)
from retrocam.pipeline import lit_ir_gate
from retrocam.recording.sdk_files import is_realsense_sdk_recording
from tests.backends.realsense_device import SoftwareD435, read_pairs
from tests.conftest import assert_fused_close_to_truth, fusing_processor

MARKERS = MarkersConfig(sizes_m={23: 0.10})


def open_camera(sw: SoftwareD435, **options: object) -> RealSenseCamera:
    return RealSenseCamera("front", device=sw.device, **options).open()


# -- finding devices and opening streams ------------------------------------------------------


def test_without_a_camera_the_error_says_what_is_connected() -> None:
    # The real SDK enumerates the USB bus here; CI has no RealSense device.
    cam = RealSenseCamera("front", serial="000000000000")
    with pytest.raises(DeviceNotFoundError, match=r"serial 000000000000 found; connected .*: none"):
        cam.open()
    assert not cam.is_open


def test_pairs_carry_stamps_intrinsics_extrinsics_and_metadata() -> None:
    sw = SoftwareD435()
    p = sw.renders.preset
    with open_camera(sw) as cam:
        pairs = read_pairs(cam, 4, sw)
        info = cam.info
    assert (info.model, info.serial, info.firmware, info.connection) == (
        "Intel RealSense D435",
        "841612070001",
        "5.13.0.50",
        "USB 3.2",
    )
    for pair in pairs:
        assert pair.color.image.shape == (720, 1280, 3)
        assert pair.ir.image.shape == (480, 848)
        # Intrinsics and extrinsics survive the SDK's float32 storage to 1e-4.
        assert pair.color.model.almost_equal(p.color, atol=1e-4)
        assert pair.ir.model.almost_equal(p.ir, atol=1e-4)
        assert pair.T_color_ir.almost_equal(p.T_color_ir, atol_m=1e-6, atol_rad=1e-6)
        # The helper stamps colour 0.2 ms after infrared, on the host clock in ms.
        assert abs(pair.skew_ns - 200_000) < 1_000
        assert abs(pair.stamp_ns - time.time_ns()) < 60e9
        assert pair.color.seq == pair.ir.seq == pair.ir.metadata["frame_number"]
        assert pair.ir.metadata["timestamp_domain"] == "global_time"
        assert pair.ir.metadata["exposure_us"] == 8500
        assert pair.color.metadata["exposure_us"] == 16000
        assert np.array_equal(pair.ir.image, sw.renders.get(pair.ir.seq, False).ir.image)
    assert [p.seq for p in pairs] == [0, 1, 2, 3]


def test_colour_auto_exposure_priority_is_turned_off() -> None:
    sw = SoftwareD435()
    assert sw.color.get_option(rs.option.auto_exposure_priority) == 1
    with open_camera(sw):
        assert sw.color.get_option(rs.option.auto_exposure_priority) == 0


def test_a_requested_mode_is_used_and_an_impossible_one_lists_the_real_ones() -> None:
    sw = SoftwareD435()
    with open_camera(sw, ir="1280x720@30", color="640x480") as cam:
        pair = read_pairs(cam, 1, sw)[0]
        assert pair.ir.image.shape == (720, 1280)
        assert pair.color.image.shape == (480, 640, 3)
    cam = RealSenseCamera("front", device=sw.device, ir="1024x768@30")
    with pytest.raises(
        UnsupportedError,
        match=r"1024x768@30 is not available; the device offers: 1280x720@30, 848x480@30, 640x480@30",
    ):
        cam.open()
    with pytest.raises(ConfigError, match="front.ir: expected WIDTHxHEIGHT@FPS"):
        RealSenseCamera("front", ir="big")


def test_on_usb2_the_defaults_fall_back_with_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    sw = SoftwareD435(usb2=True)
    with caplog.at_level(logging.WARNING), open_camera(sw) as cam:
        pair = read_pairs(cam, 1, sw)[0]
        assert cam.info.connection == "USB 2.1"
    assert pair.ir.image.shape == (480, 640)
    assert pair.color.image.shape == (480, 640, 3)
    assert "USB 2 link" in caplog.text and "infrared 640x480@30" in caplog.text


@pytest.mark.parametrize("model", ["inverse_brown_conrady", "modified_brown_conrady"])
def test_brown_conrady_variants_are_fitted_to_the_sdks_own_projection(model: str) -> None:
    intr = rs.intrinsics()
    intr.width, intr.height = 1280, 720
    intr.fx, intr.fy, intr.ppx, intr.ppy = 910.0, 908.0, 641.0, 359.0
    intr.model = getattr(rs.distortion, model)
    intr.coeffs = [0.03, -0.02, 0.0008, -0.0004, 0.004]
    conv = camera_model(intr)
    assert not conv.exact and conv.source_model == model
    # Checked independently of the fitted grid: off-grid rays projected by the SDK and by us.
    rays = np.array(
        [[x, y, 1.0] for x in (-0.68, -0.31, 0.05, 0.4, 0.69) for y in (-0.38, 0.1, 0.39)]
    )
    sdk = np.array([rs.rs2_project_point_to_pixel(intr, list(r)) for r in rays])
    if model == "inverse_brown_conrady":
        # The SDK projects with this model only approximately; compare through deprojection.
        px = conv.model.project(rays)
        back = np.array([rs.rs2_deproject_pixel_to_point(intr, list(p), 1.0) for p in px])
        err = np.linalg.norm(back[:, :2] - rays[:, :2], axis=1) * intr.fx
    else:
        err = np.linalg.norm(conv.model.project(rays) - sdk, axis=1)
    assert err.max() < 0.1, err.max()  # a tenth of a pixel: below corner-detection noise


def test_zero_coefficients_mean_no_distortion() -> None:
    zero = rs.intrinsics()
    zero.width, zero.height, zero.fx, zero.fy, zero.ppx, zero.ppy = (
        640,
        480,
        600.0,
        600.0,
        320.0,
        240.0,
    )
    zero.model, zero.coeffs = rs.distortion.inverse_brown_conrady, [0.0] * 5
    assert camera_model(zero).exact and not np.any(camera_model(zero).model.D)


# -- the projector -------------------------------------------------------------------------


def test_emitter_is_set_at_open_and_read_back_from_the_device() -> None:
    sw = SoftwareD435()
    sw.stereo.set_option(rs.option.emitter_enabled, 1)
    with open_camera(sw, emitter="off") as cam:
        control = cam.capability(EmitterControl)
        assert control is not None
        assert sw.stereo.get_option(rs.option.emitter_enabled) == 0
        assert control.get_emitter().mode == "off"
        state = control.set_emitter("on", 210)
        assert (state.mode, state.laser_power_mw) == ("on", 210.0)
        assert sw.stereo.get_option(rs.option.laser_power) == 210
        pairs = read_pairs(cam, 3, sw)
        assert all(
            p.emitter_on is True and p.ir.metadata["emitter_source"] == "metadata" for p in pairs
        )
        assert all(p.ir.metadata["laser_power_mw"] == 210 for p in pairs)
        control.set_emitter("off")
        # Frames already in the syncer were lit; the ones after the switch are not.
        later = read_pairs(cam, 6, sw)[-2:]
        assert all(p.emitter_on is False for p in later)


def test_interleaved_mode_alternates_and_the_ir_gate_skips_lit_frames() -> None:
    sw = SoftwareD435()
    with open_camera(sw, emitter="interleaved") as cam:
        assert sw.stereo.get_option(rs.option.emitter_on_off) == 1
        pairs = read_pairs(cam, 6, sw)
    lit = [p.emitter_on for p in pairs]
    assert lit == [sw.lit(p.ir.seq) for p in pairs] and set(lit) == {True, False}
    assert all(p.ir.metadata["emitter_mode"] == "interleaved" for p in pairs)
    assert all(p.ir.metadata["sequence_id"] == p.ir.seq % 2 for p in pairs)
    proc = fusing_processor(MARKERS)
    skip, detect_all = lit_ir_gate("skip"), lit_ir_gate("detect")
    assert skip is not None and detect_all is None
    for pair in pairs:
        result = proc.process(pair, detect_ir=skip(pair))
        assert result.ir_skipped is bool(pair.emitter_on)
        assert result.color, "colour is detected on every frame"
        if not pair.emitter_on:
            assert {d.id for d in result.ir} == {7, 23}


def test_lying_metadata_is_caught_by_the_image(caplog: pytest.LogCaptureFixture) -> None:
    sw = SoftwareD435(metadata="inverted")
    with caplog.at_level(logging.WARNING), open_camera(sw, emitter="interleaved") as cam:
        pairs = read_pairs(cam, 6, sw)
        disagreements = cam.emitter_disagreements
    for pair in pairs:
        assert pair.emitter_on is sw.lit(pair.ir.seq)
        assert pair.ir.metadata["emitter_source"] == "image"
    assert disagreements >= 6
    assert "trusting the image" in caplog.text


def test_missing_metadata_is_decided_by_the_image() -> None:
    sw = SoftwareD435(metadata="none")
    with open_camera(sw, emitter="interleaved") as cam:
        pairs = read_pairs(cam, 4, sw)
    assert [p.emitter_on for p in pairs] == [sw.lit(p.ir.seq) for p in pairs]
    assert {p.ir.metadata["emitter_source"] for p in pairs} == {"image"}


def test_unsupported_emitter_requests_name_the_reason() -> None:
    sw = SoftwareD435()
    with open_camera(sw) as cam:
        control = cam.capability(EmitterControl)
        assert control is not None
        with pytest.raises(UnsupportedError, match="in steps of 30"):
            control.set_emitter("on", 100)
        with pytest.raises(UnsupportedError, match=r"0\.\.360 mW"):
            control.set_emitter("on", 390)
        assert control.get_emitter().mode == "off"
    old = SoftwareD435(firmware="5.10.6.0")
    with pytest.raises(
        UnsupportedError, match="needs firmware 5.11.3 or newer; this device runs 5.10.6.0"
    ):
        open_camera(old, emitter="interleaved")
    no_toggle = SoftwareD435(interleave=False)
    with open_camera(no_toggle) as cam:
        control = cam.capability(EmitterControl)
        assert control is not None and control.modes == ("off", "on")
        with pytest.raises(UnsupportedError, match="emitter_on_off option"):
            control.set_emitter("interleaved")
    no_projector = SoftwareD435(projector=False)
    with open_camera(no_projector) as cam:
        assert cam.capability(EmitterControl) is None
    with pytest.raises(UnsupportedError, match="no IR projector"):
        open_camera(SoftwareD435(projector=False), emitter="on")


# -- files ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sdk_recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[int, np.ndarray]]:
    """A .db3 written by rs.recorder from the software D435 in interleaved mode."""
    path = tmp_path_factory.mktemp("sdk") / "rec.db3"
    sw = SoftwareD435()
    with open_camera(sw, emitter="interleaved", record_to=path) as cam:
        pairs = read_pairs(cam, 8, sw)
    return path, {p.ir.seq: p.ir.image for p in pairs}


def test_an_sdk_recording_plays_back_with_its_calibration_and_emitter_state(
    sdk_recording: tuple[Path, dict[int, np.ndarray]],
) -> None:
    path, ir_images = sdk_recording
    assert is_realsense_sdk_recording(path)
    p = SoftwareD435().renders.preset
    with RealSenseCamera("rec", file=path, speed=0) as cam:
        assert cam.can_wait and cam.info.connection == "file"
        pairs = list(cam.pairs(timeout=2.0))
        control = cam.capability(EmitterControl)
        assert control is not None and control.get_emitter().mode == "interleaved"
        with pytest.raises(UnsupportedError, match="recording"):
            control.set_emitter("off")
    # Every pair read live is in the file (the syncer may pair the file's first frames too).
    played = {pair.ir.seq: pair for pair in pairs}
    assert set(ir_images) <= set(played)
    for seq, image in ir_images.items():
        pair = played[seq]
        assert np.array_equal(pair.ir.image, image)
        assert pair.emitter_on is (seq % 2 == 0)
        assert pair.color.model.almost_equal(p.color, atol=1e-4)
        assert pair.T_color_ir.almost_equal(p.T_color_ir, atol_m=1e-6, atol_rad=1e-6)


def test_playback_loops_when_asked(sdk_recording: tuple[Path, dict[int, np.ndarray]]) -> None:
    path, ir_images = sdk_recording
    with RealSenseCamera("rec", file=path, speed=0, loop=True) as cam:
        pairs = list(cam.pairs(timeout=2.0, limit=3 * len(ir_images)))
    assert len(pairs) == 3 * len(ir_images)
    seqs = [p.ir.seq for p in pairs]
    assert seqs.count(min(ir_images)) >= 2


def test_replay_command_picks_the_sdk_by_content(
    sdk_recording: tuple[Path, dict[int, np.ndarray]],
) -> None:
    path, ir_images = sdk_recording
    out = subprocess.run(
        [sys.executable, "-m", "retrocam", "replay", str(path), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    import json

    lines = [json.loads(line) for line in out.stdout.splitlines()]
    assert len(lines) >= len(ir_images)
    assert {line["camera"] for line in lines} == {"realsense"}
    fused = [m for line in lines for m in line["markers"] if m["sources"] == ["rgb", "ir"]]
    assert fused, "unlit IR frames fuse with colour"
    assert {line["emitter"] for line in lines} == {True, False}


def test_a_corrupt_sdk_file_is_one_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "broken.db3"
    bad.write_bytes(b"SQLite format 3\x00" + b"\x00" * 200)
    with pytest.raises(RecordingError, match="broken.db3: librealsense cannot play this file"):
        RealSenseCamera("rec", file=bad).open()
    out = subprocess.run(
        [sys.executable, "-m", "retrocam", "run", "-c", "/dev/stdin"],
        input=f"cameras:\n  rec: {{backend: realsense, file: {bad}}}\noutputs: [stdout]\n",
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode != 0
    assert "Traceback" not in out.stderr and "librealsense cannot play this file" in out.stderr


def test_record_command_records_a_realsense_camera_through_the_sdk(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # USB enumeration is the one thing replaced: the CLI finds the software D435.
    sw = SoftwareD435()
    monkeypatch.setattr(camera_module, "find_device", lambda ctx, serial: sw.device)
    out = tmp_path / "robot.db3"
    sw.start(fps=30)
    try:
        status = main(
            ["record", "--camera", "realsense:841612070001", "-o", str(out), "--frames", "5"]
        )
    finally:
        sw.stop()
    assert status == 0
    assert is_realsense_sdk_recording(out)
    with RealSenseCamera("rec", file=out, speed=0) as cam:
        assert len(list(cam.pairs(timeout=2.0))) >= 5
    bag = tmp_path / "x.bag"
    assert (
        main(["record", "--camera", "realsense:841612070001", "-o", str(bag), "--frames", "1"]) == 2
    )
    assert "records only .db3" in capsys.readouterr().err and not bag.exists()


# -- faults --------------------------------------------------------------------------------


def test_a_silent_device_is_lost_within_bounded_time_and_reopens() -> None:
    sw = SoftwareD435().start(fps=30)
    cam = RealSenseCamera("front", device=sw.device, lost_after_s=0.5)
    try:
        with cam:
            assert cam.read(timeout=3.0).color.image.shape == (720, 1280, 3)
            sw.stop()
            t0 = time.monotonic()
            with pytest.raises(DeviceLostError, match="no frames .* for"):
                read_until_an_error(cam)
            # lost_after_s plus one poll interval, with slack for a loaded CI machine.
            assert time.monotonic() - t0 < 1.5
        sw.start(fps=30)
        with cam:
            assert cam.read(timeout=3.0).ir.image.shape == (480, 848)
    finally:
        sw.stop()


def read_until_an_error(cam: RealSenseCamera) -> None:
    """Read (the pairs still queued, then timeouts) until something other than a timeout."""
    while True:
        try:
            cam.read(timeout=0.2)
        except FrameTimeoutError:
            continue


class _Unplugged:
    """An ``rs.event_information`` reporting that ``device`` went away (the SDK has no way
    to raise a devices-changed event without a USB device)."""

    def __init__(self, device: object) -> None:
        self.device = device

    def was_removed(self, device: object) -> bool:
        return device is self.device

    def get_new_devices(self) -> list[object]:
        return []


def test_an_unplug_event_ends_reading_at_once() -> None:
    sw = SoftwareD435()
    with open_camera(sw) as cam:
        read_pairs(cam, 1, sw)
        watch = cam.device_watch
        assert watch is not None
        watch.on_devices_changed(_Unplugged(sw.device))
        t0 = time.monotonic()
        with pytest.raises(DeviceLostError, match="disconnected"):
            cam.read(timeout=5.0)
        # At once (1 ms typically), not after the 5 s read timeout; the rest is room for a
        # stall of the machine (200 ms seen in CI).
        assert time.monotonic() - t0 < 2.5


def test_dropped_frames_and_unpaired_frames_are_counted() -> None:
    sw = SoftwareD435()
    with open_camera(sw) as cam:
        read_pairs(cam, 2, sw)
        before = cam.stats.dropped_frames
        sw.frame_number += 3  # the device skipped three frames
        sw.feed(color=False)  # and this one came without its colour partner
        read_pairs(cam, 2, sw)
        assert cam.stats.dropped_frames - before >= 3
        assert cam.stats.unpaired_ir >= 1


def test_reading_runs_concurrently_with_emitter_switching() -> None:
    # The daemon switches the projector from a control thread while the camera streams.
    sw = SoftwareD435().start(fps=60)
    errors: list[BaseException] = []
    try:
        with RealSenseCamera("front", device=sw.device) as cam:
            control = cam.capability(EmitterControl)
            assert control is not None

            def toggle() -> None:
                try:
                    for i in range(20):
                        control.set_emitter(("off", "on", "interleaved")[i % 3])
                except BaseException as exc:
                    errors.append(exc)

            t = threading.Thread(target=toggle)
            t.start()
            pairs = list(cam.pairs(timeout=3.0, limit=20))
            t.join()
    finally:
        sw.stop()
    assert not errors and len(pairs) == 20


# -- packaging -----------------------------------------------------------------------------


def test_without_the_sdk_the_backend_is_unavailable_with_a_hint() -> None:
    code = (
        "import sys; sys.modules['pyrealsense2'] = None\n"
        "import retrocam\n"
        "from retrocam.backends.registry import load_backend\n"
        "from retrocam.errors import BackendUnavailableError\n"
        "try:\n    load_backend('realsense')\nexcept BackendUnavailableError as e:\n    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "pip install 'retrocam[realsense]'" in out.stdout


def test_a_missing_system_library_is_named() -> None:
    exc = ImportError("libusb-1.0.so.0: cannot open shared object file: No such file or directory")
    assert _missing_shared_library(exc) == "libusb-1.0.so.0"
    assert _missing_shared_library(ImportError("No module named 'x'")) is None


def test_detection_on_realsense_pairs_matches_the_ground_truth() -> None:
    # Tolerances as in test_pipeline.py: 1% of distance and 1.5 degrees for fused poses.
    sw = SoftwareD435()
    proc = fusing_processor(MARKERS)
    with open_camera(sw) as cam:
        pairs = read_pairs(cam, 4, sw)
    for pair in pairs:
        assert_fused_close_to_truth(proc.process(pair), sw.truth(pair.color.seq), 0.01, 1.5)


def _grey_camera(sw: SoftwareD435, **options: object) -> RealSenseCamera:
    """A camera as the daemon opens it when no output takes colour images."""
    cam = RealSenseCamera("front", device=sw.device, **options)
    cam.color_wanted = False
    return cam.open()


def test_the_yuyv_luma_is_opencvs_stretch_of_every_luma_byte() -> None:
    """The one-pass luma (corners/tone_kernels.studio_luma through ``_STUDIO_TABLE``) is
    what OpenCV's three calls made of a YUYV image (the luma, a saturating subtract of 16,
    a scale by 255/219), to the bit: on every byte value and on a random 1280x720 frame
    whose chroma bytes must not leak in."""
    table = camera_module._STUDIO_TABLE
    levels = np.arange(256)
    np.testing.assert_array_equal(table, np.clip(np.round((levels - 16) * 255 / 219), 0, 255))
    rng = np.random.default_rng(11)
    yuyv = rng.integers(0, 256, (720, 1280, 2), dtype=np.uint8)
    yuyv[0, :256, 0] = levels
    want = cv2.convertScaleAbs(
        cv2.subtract(cv2.cvtColor(yuyv, cv2.COLOR_YUV2GRAY_YUY2), 16),  # type: ignore[call-overload]
        alpha=255.0 / 219.0,
    )
    got = np.empty((720, 1280), np.uint8)
    luma_kernel()(read_only(yuyv, np.uint8), table, got)
    np.testing.assert_array_equal(got, want)
    # The chroma is left out: the same luma bytes under other chroma give the same grey.
    yuyv[:, :, 1] = 255 - yuyv[:, :, 1]
    again = np.empty_like(got)
    luma_kernel()(read_only(yuyv, np.uint8), table, again)
    np.testing.assert_array_equal(again, want)


def test_colour_only_detection_reads_is_opened_as_grey_yuyv() -> None:
    # No output takes colour (color_format auto): colour is opened in the sensor's own
    # YUYV and its luma, stretched from BT.601's studio range (16-235) to 0-255 as
    # librealsense's BGR is, is the image; an output that takes colour (or bgr asked
    # for) gets BGR, as before.
    sw = SoftwareD435()
    with _grey_camera(sw) as cam:
        (pair,) = read_pairs(cam, 1, sw)
        assert sw.color.get_active_streams()[0].format() == rs.format.yuyv
    bgr = sw.renders.get(pair.color.seq, False).color.image
    luma = sw.yuyv(bgr, sw.yuyv_profiles[(1280, 720, 30)])[:, :, 0].astype(float)
    assert pair.color.image.shape == (720, 1280) and pair.color.image.dtype == np.uint8
    np.testing.assert_array_equal(
        pair.color.image, np.clip(np.round((luma - 16.0) * 255.0 / 219.0), 0, 255)
    )
    # That is the grey detection takes of the BGR image, to two levels (the luma's
    # rounding, stretched by 255/219).
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(int)
    assert np.abs(pair.color.image.astype(int) - grey).max() <= 2
    assert pair.color.metadata["decoded_grey"] is True
    for options, wanted in (({}, True), ({"color_format": "bgr"}, False)):
        sw = SoftwareD435()
        cam = RealSenseCamera("front", device=sw.device, **options)
        cam.color_wanted = wanted
        with cam.open():
            (pair,) = read_pairs(cam, 1, sw)
        assert pair.color.image.shape == (720, 1280, 3)
        assert np.array_equal(pair.color.image, sw.renders.get(pair.color.seq, False).color.image)


def test_grey_is_asked_for_even_with_an_output_that_takes_colour() -> None:
    sw = SoftwareD435()
    cam = RealSenseCamera("front", device=sw.device, color_format="grey")
    assert cam.color_wanted
    with cam.open():
        (pair,) = read_pairs(cam, 1, sw)
    assert pair.color.image.ndim == 2


def test_a_device_without_yuyv_gives_colour_in_bgr_all_the_same() -> None:
    sw = SoftwareD435(yuyv=False)
    with _grey_camera(sw) as cam:
        (pair,) = read_pairs(cam, 1, sw)
    assert pair.color.image.shape == (720, 1280, 3)


def test_detection_on_grey_colour_matches_the_ground_truth() -> None:
    # The same tolerances as on BGR pairs above: the luma is what detection reads of BGR.
    sw = SoftwareD435()
    proc = fusing_processor(MARKERS)
    with _grey_camera(sw) as cam:
        pairs = read_pairs(cam, 4, sw)
    for pair in pairs:
        assert pair.color.image.ndim == 2
        assert_fused_close_to_truth(proc.process(pair), sw.truth(pair.color.seq), 0.01, 1.5)


def test_end_of_a_file_is_end_of_stream(sdk_recording: tuple[Path, dict[int, np.ndarray]]) -> None:
    path, _ = sdk_recording
    with RealSenseCamera("rec", file=path, speed=0) as cam:
        list(cam.pairs(timeout=2.0))
        with pytest.raises(EndOfStreamError):
            cam.read(timeout=2.0)


def test_a_ros1_bag_in_the_sdks_layout_is_recognised_and_a_broken_one_is_one_clear_line(
    tmp_path: Path,
) -> None:
    # realsense-viewer (SDK < 2.58) wrote ROS 1 .bag files with /device_0/... topics. This
    # one has the layout but no real SDK content, so playback must fail clearly.
    from tests.bags import BagBuilder

    path = tmp_path / "viewer.bag"
    bag = BagBuilder(path, 1)
    bag.write("/device_0/info", "std_msgs/msg/String", 1, bag.msg("std_msgs/msg/String", data="x"))
    bag.close()
    assert is_realsense_sdk_recording(path)
    assert not is_realsense_sdk_recording(tmp_path / "missing.bag")
    out = subprocess.run(
        [sys.executable, "-m", "retrocam", "replay", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode != 0 and "Traceback" not in out.stderr
    assert "viewer.bag" in out.stderr


def test_the_realsense_backend_meets_the_camera_contract() -> None:
    from tests.backends.test_conformance import check_contract

    sw = SoftwareD435().start(fps=30)
    try:
        check_contract(RealSenseCamera("conf", device=sw.device))
    finally:
        sw.stop()


class SoftwareD435Camera(RealSenseCamera):
    """The realsense backend bound to one software D435 (what USB enumeration would find)."""

    device_for_tests: SoftwareD435 | None = None

    def __init__(self, *args: object, **kwargs: object) -> None:
        assert SoftwareD435Camera.device_for_tests is not None
        super().__init__(*args, device=SoftwareD435Camera.device_for_tests.device, **kwargs)  # type: ignore[arg-type]


def test_the_daemon_streams_a_realsense_and_switches_its_projector_over_zenoh(
    monkeypatch: pytest.MonkeyPatch,
) -> None:

    from retrocam.backends import registry
    from retrocam.config import parse_config
    from retrocam.daemon import Daemon
    from tests.conftest import REPO
    from tests.test_zenoh import client, free_port

    sw = SoftwareD435().start(fps=30)
    SoftwareD435Camera.device_for_tests = sw
    monkeypatch.setitem(
        registry.BUILTIN, "swd435", "tests.backends.test_realsense:SoftwareD435Camera"
    )
    port = free_port()
    cfg = parse_config(
        {
            "cameras": {"front": {"backend": "swd435", "emitter": "off"}},
            "outputs": [{"zenoh": {"listen": [f"tcp/127.0.0.1:{port}"]}}],
        },
        "test",
        REPO,
    )
    d = Daemon(cfg)
    t = threading.Thread(target=d.run, daemon=True)
    t.start()
    user = client(port)
    try:
        assert d.ready.wait(15)
        from retrocam.cli.zenoh_client import query

        state = query(user, "retrocam/front/emitter?mode=interleaved;laser_power_mw=120", 5.0)
        assert state == {
            "camera": "front",
            "mode": "interleaved",
            "laser_power_mw": 120.0,
        }
        # The device itself was switched, and the frames now alternate.
        assert sw.stereo.get_option(rs.option.emitter_on_off) == 1
        time.sleep(1.0)
        cam = query(user, "retrocam/front/status", 5.0)
        assert cam["state"] == "streaming" and cam["emitter"]["mode"] == "interleaved"
        assert cam["device"]["serial"] == "841612070001"
    finally:
        user.close()
        d.request_stop()
        t.join(5)
        sw.stop()
        SoftwareD435Camera.device_for_tests = None
    assert not t.is_alive()


@pytest.mark.parametrize("source", ["live", "recording"])
def test_frames_on_the_hardware_clock_are_paired_by_timestamp_when_the_syncer_cannot(
    tmp_path: Path, source: str, caplog: pytest.LogCaptureFixture
) -> None:
    # A D435 with global_time_enabled off stamps its frames from power-up; librealsense's
    # syncer then hands out every frame alone (1 pair of 8 without the fallback).
    sw = SoftwareD435(clock="hardware")
    if source == "live":
        with open_camera(sw) as cam:
            pairs = read_pairs(cam, 8, sw)
            pairing = cam.pairing
            unpaired = cam.stats.unpaired_color + cam.stats.unpaired_ir
    else:
        path = tmp_path / "hw.db3"
        with open_camera(sw, record_to=path) as cam:
            read_pairs(cam, 8, sw)
        with RealSenseCamera("rec", file=path, speed=0) as cam:
            pairs = list(cam.pairs(timeout=2.0))
            pairing = cam.pairing
            unpaired = cam.stats.unpaired_color + cam.stats.unpaired_ir
    assert len(pairs) >= 7 and unpaired <= 2
    assert pairing == "timestamps"
    assert "pairing colour and IR by their timestamps instead" in caplog.text
    for p in pairs:
        assert p.color.seq == p.ir.seq  # each colour frame met the IR frame of its moment
