"""Images to and from ``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage``.

Raw encodings read: ``bgr8``, ``rgb8``, ``bgra8``, ``rgba8``, ``mono8``,
``8UC1``, ``8UC3``, ``mono16``, ``16UC1`` and ``32FC1`` (clipped to 16 bits),
either byte order, any row padding.

Compressed formats follow image_transport: the ``format`` field reads
``"<encoding>; jpeg compressed bgr8"``, ``"<encoding>; png compressed "`` (png
keeps 16 bits, so ``16UC1; png compressed`` is lossless IR), or just ``jpeg`` /
``png``; compressed_depth_image_transport's ``"16UC1; compressedDepth png"``
(with its 12-byte header) is read too.

Decoding straight to grey (``decode_image(msg, grey=True)``, what replay does
for IR): a JPEG is decoded with ``IMREAD_GRAYSCALE``, which takes the luma
plane only and skips chroma upsampling and the colour conversion (a pair of
1280x720 colour and 848x480 grey JPEGs: 3.2 ms of CPU instead of 4.5-5.6 ms,
and detection's ``cvtColor`` of 0.2 ms is spared; a grey JPEG costs the same
either way). It equals ``cvtColor(BGR2GRAY)`` of the colour
decode within JPEG's rounding (at most a few grey levels, on a handful of
pixels). PNG and raw images are decoded as they are and then converted, so a
16-bit PNG stays 16 bits.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from .messages import header, msg_class

Compression = str  # "raw" | "jpeg" | "png"

_CHANNELS = {
    "bgr8": 3,
    "rgb8": 3,
    "8UC3": 3,
    "bgra8": 4,
    "rgba8": 4,
    "mono8": 1,
    "8UC1": 1,
    "mono16": 1,
    "16UC1": 1,
    "32FC1": 1,
}
_DTYPE = {"mono16": np.uint16, "16UC1": np.uint16, "32FC1": np.float32}
#: How every JPEG file starts (SOI marker, then the first segment's marker byte).
_JPEG_MAGIC = b"\xff\xd8\xff"


class ImageDecodeError(ValueError):
    """An image message that cannot be turned into an array."""


def image_to_msg(image: NDArray[Any], stamp_ns: int, frame_id: str) -> Any:
    """A raw ``sensor_msgs/msg/Image``: BGR colour as ``bgr8``, IR as ``mono8`` or ``mono16``."""
    img = np.ascontiguousarray(image)
    if img.ndim == 3:
        encoding = "bgr8"
    elif img.dtype == np.uint16:
        encoding = "mono16"
    else:
        encoding = "mono8"
    data = img.view(np.uint8).reshape(-1)
    return msg_class("sensor_msgs/msg/Image")(
        header=header(stamp_ns, frame_id),
        height=img.shape[0],
        width=img.shape[1],
        encoding=encoding,
        is_bigendian=0,
        step=img.shape[1] * img.itemsize * (img.shape[2] if img.ndim == 3 else 1),
        data=data,
    )


def compress_image(
    image: NDArray[Any], stamp_ns: int, frame_id: str, fmt: str, jpeg_quality: int = 90
) -> Any:
    """A ``sensor_msgs/msg/CompressedImage`` in image_transport's ``jpeg`` or ``png`` format."""
    img = np.ascontiguousarray(image)
    if img.ndim == 3:
        encoding, target = "bgr8", "bgr8"
    else:
        encoding, target = ("16UC1" if img.dtype == np.uint16 else "mono8"), ""
    if fmt == "jpeg":
        if img.dtype != np.uint8:
            msg = "JPEG holds 8-bit images only; use png for 16-bit IR"
            raise ValueError(msg)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    elif fmt == "png":
        ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    else:
        msg = f"unknown compression {fmt!r} (jpeg or png)"
        raise ValueError(msg)
    if not ok:
        msg = f"OpenCV could not encode a {img.dtype} {img.shape} image as {fmt}"
        raise ValueError(msg)
    return msg_class("sensor_msgs/msg/CompressedImage")(
        header=header(stamp_ns, frame_id),
        format=f"{encoding}; {fmt} compressed {target}",
        data=np.asarray(buf, dtype=np.uint8).reshape(-1),
    )


def msg_to_array(msg: Any) -> NDArray[Any]:
    """The pixels of a raw ``Image`` as uint8 BGR (colour) or uint8/uint16 (single channel)."""
    encoding = str(msg.encoding)
    if encoding not in _CHANNELS:
        known = ", ".join(_CHANNELS)
        raise ImageDecodeError(f"image encoding {encoding!r} is not supported (supported: {known})")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    channels = _CHANNELS[encoding]
    dtype = np.dtype(_DTYPE.get(encoding, np.uint8))
    if msg.is_bigendian and dtype.itemsize > 1:
        dtype = dtype.newbyteorder(">")
    row_bytes = w * channels * dtype.itemsize
    raw = np.frombuffer(memoryview(msg.data), dtype=np.uint8)
    if step < row_bytes or raw.size < step * h:
        raise ImageDecodeError(
            f"image data is {raw.size} bytes, too short for {w}x{h} {encoding} (step {step})"
        )
    rows = raw[: step * h].reshape(h, step)[:, :row_bytes]
    pixels = (
        np.ascontiguousarray(rows).view(dtype).reshape(h, w, channels)
        if channels > 1
        else (np.ascontiguousarray(rows).view(dtype).reshape(h, w))
    )
    return _normalise(pixels, encoding)


def _normalise(pixels: NDArray[Any], encoding: str) -> NDArray[Any]:
    if encoding == "rgb8":
        return np.asarray(cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR))
    if encoding == "rgba8":
        return np.asarray(cv2.cvtColor(pixels, cv2.COLOR_RGBA2BGR))
    if encoding == "bgra8":
        return np.asarray(cv2.cvtColor(pixels, cv2.COLOR_BGRA2BGR))
    if encoding == "32FC1":
        return np.clip(np.nan_to_num(pixels.astype(np.float32)), 0, 65535).astype(np.uint16)
    if pixels.dtype.byteorder == ">":
        return pixels.astype(pixels.dtype.newbyteorder("="))
    return pixels


def compressed_to_array(msg: Any, grey: bool = False) -> NDArray[Any]:
    """The pixels of a ``CompressedImage`` (jpeg, png or compressedDepth png).

    Args:
        grey: one channel wanted: a JPEG is decoded to grey directly, anything
            else converted after decoding (16 bits kept).
    """
    fmt = str(msg.format)
    data = np.frombuffer(memoryview(msg.data), dtype=np.uint8)
    if "compresseddepth" in fmt.lower():
        data = data[12:]  # compressed_depth_image_transport's ConfigHeader precedes the PNG
    is_jpeg = data[:3].tobytes() == _JPEG_MAGIC
    img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE if grey and is_jpeg else cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ImageDecodeError(
            f"cannot decode compressed image (format {fmt!r}, {data.size} bytes)"
        )
    original = fmt.split(";", maxsplit=1)[0].strip()
    if img.ndim == 3 and img.shape[2] == 4:
        code = cv2.COLOR_BGRA2GRAY if grey else cv2.COLOR_BGRA2BGR
        return np.asarray(cv2.cvtColor(img, code))
    if img.ndim == 3 and original == "rgb8" and "bgr8" not in fmt:
        # An encoder that kept RGB order (no image_transport target format): swap to BGR.
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY if grey else cv2.COLOR_RGB2BGR))
    if img.ndim == 3 and grey:
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    return np.asarray(img)


def decode_image(msg: Any, grey: bool = False) -> NDArray[Any]:
    """The pixels of an ``Image`` or ``CompressedImage``; one channel if ``grey``."""
    if hasattr(msg, "format"):
        return compressed_to_array(msg, grey)
    pixels = msg_to_array(msg)
    return as_ir(pixels) if grey else pixels


def as_color(image: NDArray[Any]) -> NDArray[np.uint8]:
    """A BGR uint8 image from a decoded colour topic (mono colour cameras become grey BGR)."""
    if image.ndim == 2:
        img8 = image if image.dtype == np.uint8 else (image >> 8).astype(np.uint8)
        return np.asarray(cv2.cvtColor(img8, cv2.COLOR_GRAY2BGR))
    return image.astype(np.uint8, copy=False)


def as_ir(image: NDArray[Any]) -> NDArray[Any]:
    """A single-channel uint8/uint16 image from a decoded IR topic."""
    if image.ndim == 3:
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    return image
