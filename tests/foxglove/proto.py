"""Protobuf messages decoded by the schema a Foxglove server advertises, without protobuf.

The SDK's typed channels send protobuf, and advertise each channel's schema as a
``google.protobuf.FileDescriptorSet`` (base64). The ``protobuf`` package is not a
dependency, so this reads the wire format itself (varints, fixed 32/64-bit,
length-delimited) and the descriptor set with ``descriptor.proto``'s field numbers,
then decodes messages into dicts by the advertised field names. A client in the
tests decodes what the server sent exactly as an outside tool would: by the
schema on the wire, not by knowing the message types.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

# descriptor.proto: FieldDescriptorProto.Type and Label values.
_DOUBLE, _FLOAT, _INT64, _UINT64, _INT32, _FIXED64, _FIXED32, _BOOL = 1, 2, 3, 4, 5, 6, 7, 8
_STRING, _MESSAGE, _BYTES, _UINT32, _ENUM = 9, 11, 12, 13, 14
_SFIXED32, _SFIXED64, _SINT32, _SINT64 = 15, 16, 17, 18
_REPEATED = 3


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, i
        shift += 7
        if shift > 70:
            raise ValueError("varint too long")


def fields(buf: bytes) -> Iterator[tuple[int, int, Any]]:
    """(field number, wire type, raw value) of every field in ``buf``."""
    i = 0
    value: Any
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            value, i = buf[i : i + 8], i + 8
        elif wire == 2:
            n, i = _varint(buf, i)
            value, i = buf[i : i + n], i + n
            if i > len(buf):
                raise ValueError("length-delimited field runs past the end")
        elif wire == 5:
            value, i = buf[i : i + 4], i + 4
        else:
            raise ValueError(f"unsupported wire type {wire}")
        yield number, wire, value


@dataclass
class Field:
    name: str
    number: int
    type: int
    repeated: bool
    type_name: str = ""


@dataclass
class Message:
    name: str
    fields: dict[int, Field] = field(default_factory=dict)


def _parse_message(buf: bytes, scope: str, out: dict[str, Message]) -> None:
    name = ""
    raw_fields: list[bytes] = []
    nested: list[bytes] = []
    for number, _, value in fields(buf):
        if number == 1:
            name = value.decode()
        elif number == 2:
            raw_fields.append(value)
        elif number == 3:
            nested.append(value)
    full = f"{scope}.{name}" if scope else name
    msg = Message(full)
    for fb in raw_fields:
        f = Field("", 0, 0, False)
        for number, _, value in fields(fb):
            if number == 1:
                f.name = value.decode()
            elif number == 3:
                f.number = value
            elif number == 4:
                f.repeated = value == _REPEATED
            elif number == 5:
                f.type = value
            elif number == 6:
                f.type_name = value.decode().lstrip(".")
        msg.fields[f.number] = f
    out[full] = msg
    for nb in nested:
        _parse_message(nb, full, out)


def descriptor_set(data: bytes) -> dict[str, Message]:
    """Every message type of a serialized ``FileDescriptorSet``, by full name."""
    out: dict[str, Message] = {}
    for number, _, file_bytes in fields(data):
        if number != 1:
            continue
        package = ""
        messages = []
        for n, _, value in fields(file_bytes):
            if n == 2:
                package = value.decode()
            elif n == 4:
                messages.append(value)
        for m in messages:
            _parse_message(m, package, out)
    return out


def _scalar(f: Field, wire: int, value: Any) -> Any:
    t = f.type
    if t == _DOUBLE:
        return struct.unpack("<d", value)[0]
    if t == _FLOAT:
        return struct.unpack("<f", value)[0]
    if t in (_INT64, _INT32):
        bits = 64
        return value - (1 << bits) if value >= 1 << (bits - 1) else value
    if t in (_UINT64, _UINT32, _ENUM):
        return value
    if t == _BOOL:
        return bool(value)
    if t in (_SINT32, _SINT64):
        return (value >> 1) ^ -(value & 1)
    if t == _FIXED64:
        return struct.unpack("<Q", value)[0]
    if t == _FIXED32:
        return struct.unpack("<I", value)[0]
    if t == _SFIXED64:
        return struct.unpack("<q", value)[0]
    if t == _SFIXED32:
        return struct.unpack("<i", value)[0]
    raise ValueError(f"unsupported field type {t}")


def _packed(f: Field, buf: bytes) -> list[Any]:
    out = []
    i = 0
    while i < len(buf):
        if f.type in (_DOUBLE, _FIXED64, _SFIXED64):
            out.append(_scalar(f, 1, buf[i : i + 8]))
            i += 8
        elif f.type in (_FLOAT, _FIXED32, _SFIXED32):
            out.append(_scalar(f, 5, buf[i : i + 4]))
            i += 4
        else:
            v, i = _varint(buf, i)
            out.append(_scalar(f, 0, v))
    return out


def decode(types: dict[str, Message], name: str, buf: bytes) -> dict[str, Any]:
    """``buf`` as message ``name`` of ``types``: field name -> value (lists for repeated).

    Fields absent on the wire are absent from the dict (proto3 sends no defaults).
    """
    msg = types[name]
    out: dict[str, Any] = {}
    for number, wire, value in fields(buf):
        f = msg.fields.get(number)
        if f is None:
            continue  # an unknown field: skipped, as protobuf does
        if f.type == _MESSAGE:
            item: Any = decode(types, f.type_name, value)
        elif f.type == _STRING:
            item = value.decode()
        elif f.type == _BYTES:
            item = bytes(value)
        elif wire == 2:  # packed repeated scalars
            out.setdefault(f.name, []).extend(_packed(f, value))
            continue
        else:
            item = _scalar(f, wire, value)
        if f.repeated:
            out.setdefault(f.name, []).append(item)
        else:
            out[f.name] = item
    return out
