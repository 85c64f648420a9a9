"""The cameras on the USB bus, seen through pyusb and sysfs, and what is wrong with their ports.

A Kinect V2 needs USB 3 and fails on ASMedia host controllers; a D435 on USB 2
loses most of its modes. Both problems are visible on the bus before any SDK
is involved: the device's negotiated speed (pyusb) and the PCI vendor of the
host controller its bus hangs off (sysfs). Functions take the pyusb backend
and the sysfs root as arguments, so they can be pointed at a test backend and
a directory tree.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class KnownDevice:
    """A USB product retrocam knows: what it is and which backend drives it."""

    model: str
    backend: str  # realsense | kinect2 | "" (a hub or a recovery-mode device, not a camera)
    note: str = ""


#: Intel RealSense D4xx product ids (vendor 8086), from librealsense's device tables.
#: D435f and D435if report the ids of the D435 and D435i (the same boards with IR-pass filters).
REALSENSE_IDS: dict[int, KnownDevice] = {
    0x0AD1: KnownDevice("RealSense D400", "realsense"),
    0x0AD2: KnownDevice("RealSense D410", "realsense"),
    0x0AD3: KnownDevice("RealSense D415", "realsense"),
    0x0AD4: KnownDevice("RealSense D430", "realsense"),
    0x0AD5: KnownDevice("RealSense D430 with tracking module", "realsense"),
    0x0AD6: KnownDevice("RealSense D4xx on USB 2 (generic)", "realsense"),
    0x0ADB: KnownDevice(
        "RealSense D4xx in recovery mode", "", "firmware recovery: update with rs-fw-update"
    ),
    0x0ADC: KnownDevice(
        "RealSense D4xx in recovery mode (USB 2)", "", "firmware recovery: update with rs-fw-update"
    ),
    0x0AF2: KnownDevice("RealSense D4xx IMU", "realsense"),
    0x0AF6: KnownDevice("RealSense D420", "realsense"),
    0x0AFE: KnownDevice("RealSense D420 with tracking module", "realsense"),
    0x0AFF: KnownDevice("RealSense D410 with tracking module", "realsense"),
    0x0B00: KnownDevice("RealSense D400 with tracking module", "realsense"),
    0x0B01: KnownDevice("RealSense D430 with tracking and RGB modules", "realsense"),
    0x0B03: KnownDevice("RealSense D460", "realsense"),
    0x0B07: KnownDevice("RealSense D435 / D435f", "realsense"),
    0x0B0C: KnownDevice("RealSense DS5U", "realsense"),
    0x0B3A: KnownDevice("RealSense D435i / D435if", "realsense"),
    0x0B49: KnownDevice("RealSense F416", "realsense"),
    0x0B4B: KnownDevice("RealSense D430i", "realsense"),
    0x0B4D: KnownDevice("RealSense D465", "realsense"),
    0x0B52: KnownDevice("RealSense F416 with RGB module", "realsense"),
    0x0B5B: KnownDevice("RealSense D405", "realsense"),
    0x0B5C: KnownDevice("RealSense D455", "realsense"),
}
#: Microsoft Kinect V2 (vendor 045e).
KINECT_IDS_TABLE: dict[int, KnownDevice] = {
    0x02D8: KnownDevice("Kinect V2", "kinect2"),
    0x02C4: KnownDevice("Kinect V2 (preview)", "kinect2"),
    0x02D9: KnownDevice("Kinect V2 hub", "", "the Kinect's internal USB hub"),
}
INTEL, MICROSOFT = 0x8086, 0x045E
#: (vendor, product) -> what it is.
KNOWN: dict[tuple[int, int], KnownDevice] = {
    **{(INTEL, pid): d for pid, d in REALSENSE_IDS.items()},
    **{(MICROSOFT, pid): d for pid, d in KINECT_IDS_TABLE.items()},
}
KINECT_IDS = {(0x045E, 0x02D8), (0x045E, 0x02C4)}
#: PCI vendor ids of USB host controllers.
PCI_VENDORS = {
    0x8086: "Intel",
    0x1033: "NEC/Renesas",
    0x1912: "Renesas",
    0x1B21: "ASMedia",
    0x1022: "AMD",
    0x1106: "VIA",
    0x1B73: "Fresco Logic",
}
ASMEDIA = 0x1B21
#: pyusb's speed constants, by name.
SPEEDS = {1: "low", 2: "full", 3: "high", 4: "super", 5: "super+"}


@dataclass(frozen=True)
class UsbCamera:
    """One known device on the bus."""

    model: str
    vendor_id: int
    product_id: int
    bus: int
    address: int
    port_path: str
    speed: str
    serial: str = ""

    @property
    def usb3(self) -> bool:
        """True on a SuperSpeed link."""
        return self.speed.startswith("super")

    @property
    def backend(self) -> str:
        """The retrocam backend that drives it; empty for hubs and recovery-mode devices."""
        return KNOWN[(self.vendor_id, self.product_id)].backend

    @property
    def note(self) -> str:
        """What to know about it (a recovery-mode device needs a firmware update)."""
        return KNOWN[(self.vendor_id, self.product_id)].note

    @property
    def id(self) -> str:
        """``vvvv:pppp``."""
        return f"{self.vendor_id:04x}:{self.product_id:04x}"

    def devnode(self, dev_root: Path = Path("/dev/bus/usb")) -> Path:
        """The usbfs node a user-space driver opens."""
        return dev_root / f"{self.bus:03d}" / f"{self.address:03d}"

    def accessible(self, dev_root: Path = Path("/dev/bus/usb")) -> bool | None:
        """Whether this user may open the device read-write; None when the node is not there."""
        node = self.devnode(dev_root)
        if not node.exists():
            return None
        return os.access(node, os.R_OK | os.W_OK)


def find_cameras(backend: Any = None) -> list[UsbCamera]:
    """Every known camera on the bus (empty when pyusb has no usable backend)."""
    import usb.core
    import usb.util

    try:
        devices = list(usb.core.find(find_all=True, backend=backend) or [])
    except usb.core.NoBackendError:
        log.debug("pyusb found no libusb backend; cannot list USB devices")
        return []
    out = []
    for dev in devices:
        key = (int(dev.idVendor), int(dev.idProduct))
        if key not in KNOWN:
            continue
        ports = getattr(dev, "port_numbers", None) or ()
        serial = ""
        try:
            if dev.iSerialNumber:
                serial = usb.util.get_string(dev, dev.iSerialNumber) or ""
        except (usb.core.USBError, ValueError, NotImplementedError):
            serial = ""  # not readable without access rights
        out.append(
            UsbCamera(
                KNOWN[key].model,
                key[0],
                key[1],
                int(dev.bus or 0),
                int(dev.address or 0),
                f"{dev.bus}-{'.'.join(map(str, ports))}" if ports else str(dev.bus),
                SPEEDS.get(int(dev.speed or 0), "unknown"),
                serial,
            )
        )
    return out


def controller_vendor(bus: int, sysfs: Path = Path("/sys")) -> int | None:
    """PCI vendor id of the host controller of USB bus ``bus``, None when unknown."""
    root_hub = sysfs / "bus" / "usb" / "devices" / f"usb{bus}"
    try:
        pci = root_hub.resolve().parent
        return int((pci / "vendor").read_text().strip(), 16)
    except (OSError, ValueError):
        return None


def port_problems(cam: UsbCamera, sysfs: Path = Path("/sys")) -> list[str]:
    """What is wrong with the port a camera is plugged into, as phrases (empty when nothing is).

    A D4xx on USB 2 streams only reduced modes; a Kinect V2 on USB 2 streams
    nothing, and on an ASMedia controller it fails.
    """
    if not cam.backend:
        return []
    problems = []
    if not cam.usb3:
        if cam.backend == "kinect2":
            problems.append(f"runs at {cam.speed} speed: it needs a USB 3 port")
        else:
            problems.append(
                f"runs at {cam.speed} speed (USB 2): only reduced modes (640x480); "
                "use a USB 3 port and cable"
            )
    if cam.backend == "kinect2" and controller_vendor(cam.bus, sysfs) == ASMEDIA:
        problems.append(
            "is on an ASMedia controller, which the Kinect V2 does not work with; "
            "use an Intel or NEC/Renesas USB 3 port"
        )
    return problems


def kinect_problems(backend: Any = None, sysfs: Path = Path("/sys")) -> list[str]:
    """Why a Kinect V2 may fail to stream, from the bus alone (empty when nothing is wrong)."""
    return [
        f"the {cam.model} at USB {cam.port_path} {problem}"
        for cam in find_cameras(backend)
        if (cam.vendor_id, cam.product_id) in KINECT_IDS
        for problem in port_problems(cam, sysfs)
    ]
