"""Checks of a robot's camera setup: what ``retrocam devices`` and ``retrocam doctor`` print.

Every check returns a ``Check``: a status (``ok``, ``warn``, ``fail``, ``skip``),
what was found, and how to fix it. The bus is read through pyusb and sysfs,
both passed in (``backend``, ``sysfs``), so the checks run against a test
backend and a directory tree as well as against the machine.
"""

from __future__ import annotations

import importlib
import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from .udev import USBFS_MEMORY_MB, installed_rules
from .usb_probe import (
    ASMEDIA,
    PCI_VENDORS,
    UsbCamera,
    controller_vendor,
    find_cameras,
    port_problems,
)

log = logging.getLogger(__name__)

Status = str  # "ok" | "warn" | "fail" | "skip"


@dataclass(frozen=True)
class Check:
    """One line of ``retrocam doctor``."""

    name: str
    status: Status
    message: str
    fix: str = ""


@dataclass(frozen=True)
class Environment:
    """Where the checks look (the real machine by default)."""

    backend: Any = None
    sysfs: Path = Path("/sys")
    dev_root: Path = Path("/dev/bus/usb")
    rules_dirs: tuple[Path, ...] = (
        Path("/etc/udev/rules.d"),
        Path("/lib/udev/rules.d"),
        Path("/usr/lib/udev/rules.d"),
    )
    realsense_serials: tuple[str, ...] | None = None  # None: ask pyrealsense2
    openni_uris: tuple[str, ...] | None = None  # None: ask OpenNI2


def _import(module: str) -> str | None:
    try:
        importlib.import_module(module)
    except ImportError as exc:
        return str(exc)
    return None


def realsense_serials() -> tuple[str, ...] | None:
    """Serials pyrealsense2 sees, None when it cannot be used."""
    try:
        import pyrealsense2 as rs
    except ImportError:
        return None
    try:
        return tuple(
            d.get_info(rs.camera_info.serial_number)
            for d in rs.context().query_devices()
            if d.supports(rs.camera_info.serial_number)
        )
    except RuntimeError:
        return ()


def openni_uris() -> tuple[str, ...] | None:
    """URIs OpenNI2 enumerates, None when OpenNI2 cannot start."""
    try:
        from .backends.kinect2 import runtime

        runtime.start()
        return tuple(runtime.enumerate_uris())
    except Exception:  # no openni package, no library: reported by the SDK checks
        return None


@dataclass(frozen=True)
class DeviceReport:
    """One camera on the bus, as ``retrocam devices`` shows it."""

    camera: UsbCamera
    accessible: bool | None
    sdk_sees_it: bool | None
    warnings: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        """For ``retrocam devices --json``."""
        c = self.camera
        return {
            **asdict(c),
            "id": c.id,
            "backend": c.backend,
            "usb3": c.usb3,
            "accessible": self.accessible,
            "sdk_sees_it": self.sdk_sees_it,
            "warnings": list(self.warnings),
        }


def device_reports(env: Environment | None = None) -> list[DeviceReport]:
    """Every known camera on the bus, with access, SDK visibility and warnings."""
    env = env or Environment()
    cams = find_cameras(env.backend)
    serials = (
        env.realsense_serials
        if env.realsense_serials is not None
        else (realsense_serials() if any(c.backend == "realsense" for c in cams) else None)
    )
    uris = (
        env.openni_uris
        if env.openni_uris is not None
        else (openni_uris() if any(c.backend == "kinect2" for c in cams) else None)
    )
    out = []
    for cam in cams:
        warnings = port_problems(cam, env.sysfs)
        if cam.note:
            warnings.append(cam.note)
        access = cam.accessible(env.dev_root)
        if access is False:
            warnings.append(
                "this user may not open it: install the udev rules (retrocam udev install)"
            )
        sees: bool | None = None
        if cam.backend == "realsense" and serials is not None:
            sees = cam.serial in serials if cam.serial else bool(serials)
        elif cam.backend == "kinect2" and uris is not None:
            sees = any(u.startswith("freenect2://") for u in uris)
        if cam.backend and sees is False:
            sdk = "pyrealsense2" if cam.backend == "realsense" else "OpenNI2 (freenect2 driver)"
            warnings.append(f"{sdk} does not see it")
        out.append(DeviceReport(cam, access, sees, tuple(warnings)))
    return out


def _sdk_checks() -> list[Check]:
    out = []
    for module, what, fix in (
        (
            "pyrealsense2",
            "RealSense SDK (pyrealsense2)",
            "pip install 'retrocam[realsense]' (and apt install libusb-1.0-0)",
        ),
        ("openni", "OpenNI2 binding (openni)", "pip install 'retrocam[kinect2]'"),
        ("zenoh", "Zenoh (eclipse-zenoh)", "pip install 'retrocam[zenoh]'"),
    ):
        err = _import(module)
        if err is None:
            out.append(Check(f"sdk {module}", "ok", f"{what} imports"))
        else:
            # Each SDK serves one camera; a robot needs only its own, so a missing one warns.
            out.append(Check(f"sdk {module}", "warn", f"{what}: {err}", fix))
    return out


def _openni_checks() -> list[Check]:
    try:
        from .backends.kinect2 import runtime
    except ImportError:
        return [Check("openni2 library", "skip", "the openni binding is not installed")]
    lib = runtime.find_library(runtime.search_dirs())
    if lib is None:
        return [
            Check("openni2 library", "fail", "libOpenNI2.so not found", runtime.INSTALL_OPENNI2),
            Check("freenect2 driver", "skip", "no OpenNI2"),
        ]
    drivers, have = runtime.drivers_of(lib)
    out = [Check("openni2 library", "ok", f"{lib}")]
    if runtime.has_freenect2(have):
        out.append(Check("freenect2 driver", "ok", f"in {drivers}"))
    else:
        out.append(
            Check(
                "freenect2 driver",
                "fail",
                f"no {runtime.FREENECT2_DRIVER} in {drivers} (drivers: {', '.join(have) or 'none'})",
                runtime.INSTALL_FREENECT2.format(drivers=drivers),
            )
        )
    return out


def _usbfs_check(env: Environment, kinect_present: bool) -> Check:
    path = env.sysfs / "module" / "usbcore" / "parameters" / "usbfs_memory_mb"
    try:
        value = int(path.read_text().strip())
    except (OSError, ValueError):
        return Check("usbfs memory", "skip", f"cannot read {path}")
    if value == 0 or value >= USBFS_MEMORY_MB:
        return Check(
            "usbfs memory",
            "ok",
            f"usbfs_memory_mb = {value}" + (" (unlimited)" if value == 0 else ""),
        )
    fix = (
        f"echo {USBFS_MEMORY_MB} | sudo tee {path} (now), and the udev rules or the kernel "
        f"parameter usbcore.usbfs_memory_mb={USBFS_MEMORY_MB} (at boot)"
    )
    status = "fail" if kinect_present else "warn"
    return Check(
        "usbfs memory",
        status,
        f"usbfs_memory_mb = {value}; the Kinect V2 needs {USBFS_MEMORY_MB}",
        fix,
    )


def _controller_checks(env: Environment, reports: list[DeviceReport]) -> list[Check]:
    out = []
    for bus in sorted({r.camera.bus for r in reports}):
        vendor = controller_vendor(bus, env.sysfs)
        name = PCI_VENDORS.get(vendor or -1, f"PCI vendor {vendor:04x}" if vendor else "unknown")
        kinect = any(r.camera.bus == bus and r.camera.backend == "kinect2" for r in reports)
        if vendor == ASMEDIA and kinect:
            out.append(
                Check(
                    f"usb controller bus {bus}",
                    "fail",
                    "ASMedia controller with a Kinect V2 on it; the Kinect V2 fails on ASMedia",
                    "use a port on an Intel or NEC/Renesas USB 3 controller",
                )
            )
        else:
            out.append(Check(f"usb controller bus {bus}", "ok", name))
    return out


def _metadata_check(reports: list[DeviceReport]) -> Check:
    """Whether per-frame metadata (the emitter state) arrives from a connected RealSense."""
    if not any(r.camera.backend == "realsense" for r in reports):
        return Check("realsense metadata", "skip", "no RealSense connected")
    try:
        import pyrealsense2 as rs
    except ImportError:
        return Check("realsense metadata", "skip", "pyrealsense2 not installed")
    try:
        pipe = rs.pipeline()
        cfg = rs.config()
        cfg.enable_stream(rs.stream.infrared, 1)
        pipe.start(cfg)
        try:
            frames = [pipe.wait_for_frames(3000).get_infrared_frame(1) for _ in range(5)]
        finally:
            pipe.stop()
    except RuntimeError as exc:
        return Check("realsense metadata", "warn", f"could not stream to check: {exc}")
    if any(f.supports_frame_metadata(rs.frame_metadata_value.frame_emitter_mode) for f in frames):
        return Check("realsense metadata", "ok", "per-frame emitter state arrives")
    return Check(
        "realsense metadata",
        "warn",
        "frames carry no emitter metadata; retrocam falls back to the image statistic",
        "install librealsense's kernel patches, or a pyrealsense2 built with the RSUSB backend",
    )


def run_checks(env: Environment | None = None, stream_check: bool = True) -> list[Check]:
    """Every check, in the order ``retrocam doctor`` prints them."""
    env = env or Environment()
    checks = _sdk_checks() + _openni_checks()
    rules = installed_rules(env.rules_dirs)
    if rules:
        checks.append(Check("udev rules", "ok", ", ".join(map(str, rules))))
    else:
        checks.append(
            Check(
                "udev rules", "warn", "no camera udev rules installed", "sudo retrocam udev install"
            )
        )
    reports = device_reports(env)
    checks.append(_usbfs_check(env, any(r.camera.backend == "kinect2" for r in reports)))
    checks += _controller_checks(env, reports)
    if not reports:
        checks.append(
            Check(
                "cameras",
                "warn",
                "no RealSense or Kinect V2 on the USB bus",
                "check cables and power",
            )
        )
    for r in reports:
        status = (
            "ok"
            if not r.warnings
            else ("fail" if r.accessible is False or not r.camera.usb3 else "warn")
        )
        text = f"{r.camera.model} at USB {r.camera.port_path} ({r.camera.speed} speed)"
        checks.append(
            Check(
                f"camera {r.camera.id}",
                status,
                text + ("; " + "; ".join(r.warnings) if r.warnings else ""),
            )
        )
    if stream_check:
        checks.append(_metadata_check(reports))
    return checks
