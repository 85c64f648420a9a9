"""A pyusb backend that presents chosen device descriptors (pyusb's backend interface is the seam).

``usb.core.find(backend=DescriptorBackend([...]))`` then sees exactly these
devices, with their bus, address, port path and negotiated speed, and nothing
else of the machine. Reading string descriptors (serial numbers) goes through
``ctrl_transfer``, which is answered from the ``serial`` given per device.
"""

from __future__ import annotations

import array
from dataclasses import dataclass, field

import usb.backend


@dataclass
class FakeUsbDevice:
    vendor: int
    product: int
    bus: int = 2
    address: int = 3
    port_numbers: tuple[int, ...] = (1,)
    speed: int = 4  # pyusb: 3 high speed (USB 2), 4 super speed (USB 3)
    serial: str = ""
    iSerialNumber: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self.iSerialNumber = 3 if self.serial else 0


class _Descriptor:
    def __init__(self, d: FakeUsbDevice) -> None:
        self.bLength = 18
        self.bDescriptorType = 1
        self.bcdUSB = 0x0300 if d.speed >= 4 else 0x0200
        self.bDeviceClass = 0xEF
        self.bDeviceSubClass = 2
        self.bDeviceProtocol = 1
        self.bMaxPacketSize0 = 9 if d.speed >= 4 else 64
        self.idVendor = d.vendor
        self.idProduct = d.product
        self.bcdDevice = 0x0100
        self.iManufacturer = 0
        self.iProduct = 0
        self.iSerialNumber = d.iSerialNumber
        self.bNumConfigurations = 1
        self.address = d.address
        self.bus = d.bus
        self.port_number = d.port_numbers[-1] if d.port_numbers else None
        self.port_numbers = d.port_numbers
        self.speed = d.speed


class DescriptorBackend(usb.backend.IBackend):  # type: ignore[misc]
    """Enumerates ``devices``; string descriptors come from their ``serial``."""

    def __init__(self, devices: list[FakeUsbDevice]) -> None:
        self.devices = devices

    def enumerate_devices(self):  # type: ignore[no-untyped-def]
        return iter(self.devices)

    def get_device_descriptor(self, dev):  # type: ignore[no-untyped-def]
        return _Descriptor(dev)

    def open_device(self, dev):  # type: ignore[no-untyped-def]
        return dev

    def close_device(self, dev_handle) -> None:  # type: ignore[no-untyped-def]
        pass

    def get_configuration(self, dev_handle):  # type: ignore[no-untyped-def]
        return 1

    def ctrl_transfer(self, dev_handle, bmRequestType, bRequest, wValue, wIndex, data, timeout):  # type: ignore[no-untyped-def]
        # GET_DESCRIPTOR(STRING): index 0 is the language list, the serial is index 3.
        index = wValue & 0xFF
        if index == 0:
            payload = bytes([4, 3, 0x09, 0x04])
        else:
            text = dev_handle.serial.encode("utf-16-le")
            payload = bytes([2 + len(text), 3]) + text
        n = min(len(data), len(payload))
        data[:n] = array.array("B", payload[:n])
        return n
