"""udev rules, `retrocam devices` and `retrocam doctor`, against a pyusb backend that presents
chosen descriptors and a sysfs tree in a temporary directory."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from retrocam import udev
from retrocam.doctor import Environment, device_reports, run_checks
from retrocam.errors import ConfigError
from retrocam.usb_probe import KNOWN, REALSENSE_IDS
from tests.conftest import REPO
from tests.usb_backend import DescriptorBackend, FakeUsbDevice

D435 = (0x8086, 0x0B07)
KINECT = (0x045E, 0x02D8)


def sysfs(tmp_path: Path, controllers: dict[int, int], usbfs_mb: int = 16) -> Path:
    """A sysfs tree: USB bus -> PCI controller vendor, and usbcore's usbfs_memory_mb."""
    root = tmp_path / "sys"
    links = root / "bus" / "usb" / "devices"
    links.mkdir(parents=True)
    for bus, vendor in controllers.items():
        pci = root / "devices" / "pci0000:00" / f"0000:00:{bus:02x}.0"
        (pci / f"usb{bus}").mkdir(parents=True)
        (pci / "vendor").write_text(f"0x{vendor:04x}\n")
        (links / f"usb{bus}").symlink_to(pci / f"usb{bus}")
    params = root / "module" / "usbcore" / "parameters"
    params.mkdir(parents=True)
    (params / "usbfs_memory_mb").write_text(f"{usbfs_mb}\n")
    return root


def dev_nodes(tmp_path: Path, devices: list[FakeUsbDevice], mode: int) -> Path:
    root = tmp_path / "dev"
    for d in devices:
        node = root / f"{d.bus:03d}" / f"{d.address:03d}"
        node.parent.mkdir(parents=True, exist_ok=True)
        node.write_bytes(b"")
        node.chmod(mode)
    return root


# -- udev ------------------------------------------------------------------------------------


def test_the_rules_in_the_repository_are_the_generated_ones() -> None:
    assert (REPO / "udev" / udev.RULES_NAME).read_text() == udev.rules("plugdev")


def test_rules_cover_every_known_id_with_group_access_and_kinect_power_settings() -> None:
    text = udev.rules("robots")
    rules = [line for line in text.splitlines() if line and not line.startswith("#")]
    for (vendor, product), _ in KNOWN.items():
        assert any(f'"{vendor:04x}"' in r and f'"{product:04x}"' in r for r in rules), (
            vendor,
            product,
        )
    assert all('MODE:="0660"' in r and 'GROUP:="robots"' in r for r in rules)
    assert not any("0666" in r for r in rules)
    # udev takes comments only on lines of their own.
    assert not any("#" in r for r in rules)
    kinect = [r for r in rules if '"045e"' in r]
    assert all('ATTR{power/control}="on"' in r for r in kinect)
    assert sum("usbfs_memory_mb" in r for r in kinect) == 2  # the two Kinect ids, not the hub
    # The recovery ids are there, so a camera stuck in recovery can be updated without root.
    assert '"0adb"' in text and '"0adc"' in text and len(REALSENSE_IDS) >= 20
    with pytest.raises(ConfigError, match="not a group name"):
        udev.rules("plug dev;rm")


def test_install_writes_the_rules_or_says_how_with_sudo(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    done = udev.install("plugdev", tmp_path / "rules.d", reload=False)
    assert done.target.read_text() == udev.rules("plugdev")
    # As a normal user the directory is not writable; the error names the command to run.
    monkeypatch.setattr(udev.os, "access", lambda path, mode: False)
    with pytest.raises(
        ConfigError, match=r"permission denied; run: sudo .*retrocam udev install --group video"
    ):
        udev.install("video", tmp_path / "other")


def test_udev_install_dry_run_changes_nothing(tmp_path: Path) -> None:
    target = tmp_path / "rules.d"
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "retrocam",
            "udev",
            "install",
            "--dry-run",
            "--rules-dir",
            str(target),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert f"would write {target / udev.RULES_NAME}" in out.stdout
    assert "would run: udevadm control --reload-rules" in out.stdout
    assert not target.exists()


# -- devices ---------------------------------------------------------------------------------


def test_devices_reports_speed_access_serial_and_sdk_visibility(tmp_path: Path) -> None:
    devs = [
        FakeUsbDevice(*D435, bus=2, address=4, port_numbers=(1,), speed=4, serial="841612070001"),
        FakeUsbDevice(*D435, bus=1, address=7, port_numbers=(3, 2), speed=3, serial="841612070002"),
        FakeUsbDevice(*KINECT, bus=3, address=2, port_numbers=(1,), speed=4),
        FakeUsbDevice(0x8086, 0x0ADB, bus=2, address=9, speed=4),  # a D4xx in recovery mode
        FakeUsbDevice(0x046D, 0x0825, bus=1, address=3),  # a webcam: not ours
    ]
    env = Environment(
        backend=DescriptorBackend(devs),
        sysfs=sysfs(tmp_path, {1: 0x8086, 2: 0x8086, 3: 0x1B21}),
        dev_root=dev_nodes(tmp_path, devs, 0o600),
        realsense_serials=("841612070001",),
        openni_uris=(),
    )
    reports = {(r.camera.bus, r.camera.address): r for r in device_reports(env)}
    assert len(reports) == 4
    good = reports[(2, 4)]
    assert good.camera.serial == "841612070001" and good.camera.usb3 and good.sdk_sees_it is True
    usb2 = reports[(1, 7)]
    assert usb2.camera.port_path == "1-3.2" and not usb2.camera.usb3
    assert any("USB 2" in w for w in usb2.warnings) and usb2.sdk_sees_it is False
    kinect = reports[(3, 2)]
    assert any("ASMedia" in w for w in kinect.warnings) and kinect.sdk_sees_it is False
    assert "recovery" in reports[(2, 9)].camera.model
    assert all(r.accessible is (os.geteuid() == 0) for r in reports.values())
    as_json = json.loads(json.dumps(good.to_json()))
    assert as_json["id"] == "8086:0b07" and as_json["backend"] == "realsense"


def test_a_device_node_the_user_cannot_open_is_flagged(tmp_path: Path) -> None:
    if os.geteuid() == 0:
        pytest.skip("root may open anything; the check needs an unprivileged user")
    devs = [FakeUsbDevice(*D435, speed=4)]
    env = Environment(
        backend=DescriptorBackend(devs),
        sysfs=sysfs(tmp_path, {2: 0x8086}),
        dev_root=dev_nodes(tmp_path, devs, 0o000),
        realsense_serials=(),
    )
    (r,) = device_reports(env)
    assert r.accessible is False and any("udev rules" in w for w in r.warnings)


# -- doctor ----------------------------------------------------------------------------------


def test_doctor_prints_one_line_per_problem_with_a_fix(tmp_path: Path) -> None:
    devs = [FakeUsbDevice(*KINECT, bus=3, address=2, speed=4)]
    env = Environment(
        backend=DescriptorBackend(devs),
        sysfs=sysfs(tmp_path, {3: 0x1B21}, usbfs_mb=16),
        dev_root=dev_nodes(tmp_path, devs, 0o660),
        rules_dirs=(tmp_path / "no-rules",),
        openni_uris=(),
    )
    checks = {c.name: c for c in run_checks(env, stream_check=False)}
    assert (
        checks["udev rules"].status == "warn"
        and "retrocam udev install" in checks["udev rules"].fix
    )
    assert (
        checks["usbfs memory"].status == "fail"
        and "usbcore.usbfs_memory_mb=64" in checks["usbfs memory"].fix
    )
    assert (
        checks["usb controller bus 3"].status == "fail"
        and "ASMedia" in checks["usb controller bus 3"].message
    )
    assert checks["camera 045e:02d8"].status == "warn"
    # With the rules, enough usbfs memory and an Intel controller, those checks pass.
    rules = tmp_path / "rules.d"
    udev.install("plugdev", rules, reload=False)
    env2 = Environment(
        backend=DescriptorBackend(devs),
        sysfs=sysfs(tmp_path / "b", {3: 0x8086}, usbfs_mb=64),
        dev_root=env.dev_root,
        rules_dirs=(rules,),
        openni_uris=("freenect2://0?serial=012345678912",),
    )
    checks2 = {c.name: c for c in run_checks(env2, stream_check=False)}
    assert [
        checks2[n].status
        for n in ("udev rules", "usbfs memory", "usb controller bus 3", "camera 045e:02d8")
    ] == [
        "ok",
        "ok",
        "ok",
        "ok",
    ]


def test_doctor_command_runs_on_this_machine() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "retrocam", "doctor", "--no-stream"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode in (0, 1) and "Traceback" not in out.stderr
    lines = [line for line in out.stdout.splitlines() if not line.startswith("       fix:")]
    assert all(re.match(r"^(ok  |WARN|FAIL|--  ) [\w .:-]+: ", line) for line in lines), lines
    assert any(
        line.startswith(("ok   sdk pyrealsense2", "WARN sdk pyrealsense2")) for line in lines
    )
