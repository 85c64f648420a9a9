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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

#: (vendor, product) -> model, for the cameras retrocam drives (and the Kinect's hub).
KNOWN_DEVICES: dict[tuple[int, int], str] = {
    (0x045E, 0x02D8): "Kinect V2",
    (0x045E, 0x02C4): "Kinect V2 (preview)",
    (0x045E, 0x02D9): "Kinect V2 hub",
    (0x8086, 0x0AD3): "RealSense D415",
    (0x8086, 0x0B07): "RealSense D435",
    (0x8086, 0x0B3A): "RealSense D435i",
    (0x8086, 0x0B5C): "RealSense D455",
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
        if key not in KNOWN_DEVICES:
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
                KNOWN_DEVICES[key],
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


def kinect_problems(backend: Any = None, sysfs: Path = Path("/sys")) -> list[str]:
    """Why a Kinect V2 may fail to stream, from the bus alone (empty when nothing is wrong)."""
    problems = []
    for cam in find_cameras(backend):
        if (cam.vendor_id, cam.product_id) not in KINECT_IDS:
            continue
        if not cam.usb3:
            problems.append(
                f"the {cam.model} at USB {cam.port_path} runs at {cam.speed} speed: it needs a USB 3 port"
            )
        vendor = controller_vendor(cam.bus, sysfs)
        if vendor == ASMEDIA:
            problems.append(
                f"the {cam.model} at USB {cam.port_path} is on an ASMedia controller, which the "
                "Kinect V2 does not work with; use an Intel or NEC/Renesas USB 3 port"
            )
    return problems
