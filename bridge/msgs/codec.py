"""Compact binary codec for the Zenoh messages.

Wire format of one message::

    b"UM" | type_id: u8 | version: u8 | msgpack array of the fields in order

msgspec does the msgpack part (≈0.3 µs per message on this machine, see
bench/codec.py) and validates every field's type and fixed length on decode.
Any payload that is not exactly a well-formed message of the expected type and
version raises MessageDecodeError, never anything else: callers count it and
drop the sample.
"""

from __future__ import annotations

from typing import TypeVar

import msgspec

from bridge.msgs.types import ALL_MESSAGE_TYPES, Message

MAGIC = b"UM"
HEADER_LEN = 4

M = TypeVar("M", bound=Message)

_ENCODER = msgspec.msgpack.Encoder()
_DECODERS: dict[type[Message], msgspec.msgpack.Decoder] = {
    cls: msgspec.msgpack.Decoder(cls) for cls in ALL_MESSAGE_TYPES
}
_BY_TYPE_ID: dict[int, type[Message]] = {cls.TYPE_ID: cls for cls in ALL_MESSAGE_TYPES}
_HEADERS: dict[type[Message], bytes] = {
    cls: MAGIC + bytes((cls.TYPE_ID, cls.VERSION)) for cls in ALL_MESSAGE_TYPES
}

if len(_BY_TYPE_ID) != len(ALL_MESSAGE_TYPES):  # a duplicated TYPE_ID is a programming error
    raise RuntimeError("duplicate TYPE_ID in bridge.msgs.types")


class MessageDecodeError(ValueError):
    """A payload that is not a valid message of the expected type and version."""

    def __init__(self, expected: str, reason: str) -> None:
        super().__init__(f"cannot decode {expected}: {reason}")
        self.expected = expected
        self.reason = reason


def encode(msg: Message) -> bytes:
    """Serialize one message with its header."""
    try:
        header = _HEADERS[type(msg)]
    except KeyError:
        raise TypeError(f"{type(msg).__name__} is not a registered message type") from None
    return header + _ENCODER.encode(msg)


def decode(cls: type[M], payload: bytes | bytearray | memoryview) -> M:
    """Decode a payload that must hold a message of type ``cls``."""
    header = _HEADERS.get(cls)
    if header is not None and isinstance(payload, bytes) and payload.startswith(header):
        # Fast path (the common case): right type and version, no copies.
        try:
            return _DECODERS[cls].decode(memoryview(payload)[HEADER_LEN:])
        except msgspec.MsgspecError as exc:
            raise MessageDecodeError(cls.__name__, str(exc)) from None
    return _decode_checked(cls, bytes(payload))


def _decode_checked(cls: type[M], data: bytes) -> M:
    """Slow path: say exactly what is wrong with the header."""
    name = cls.__name__
    if len(data) < HEADER_LEN:
        raise MessageDecodeError(name, f"payload of {len(data)} bytes is shorter than the {HEADER_LEN}-byte header")
    if data[:2] != MAGIC:
        raise MessageDecodeError(name, f"bad magic {data[:2]!r} (expected {MAGIC!r})")
    type_id, version = data[2], data[3]
    if type_id != cls.TYPE_ID:
        other = _BY_TYPE_ID.get(type_id)
        got = other.__name__ if other else f"unknown type id {type_id}"
        raise MessageDecodeError(name, f"payload holds {got}, not {name} (type id {cls.TYPE_ID})")
    if version != cls.VERSION:
        raise MessageDecodeError(name, f"version {version} received, this build speaks version {cls.VERSION}")
    try:
        return _DECODERS[cls].decode(data[HEADER_LEN:])
    except msgspec.MsgspecError as exc:
        raise MessageDecodeError(name, str(exc)) from None
    except KeyError:
        raise TypeError(f"{name} is not a registered message type") from None


def decode_any(payload: bytes | bytearray | memoryview) -> Message:
    """Decode a payload of any registered type (for loggers and tools)."""
    data = bytes(payload)
    if len(data) < HEADER_LEN or data[:2] != MAGIC:
        raise MessageDecodeError("message", "missing or bad header")
    cls = _BY_TYPE_ID.get(data[2])
    if cls is None:
        raise MessageDecodeError("message", f"unknown type id {data[2]}")
    return decode(cls, data)


def message_type_for(type_id: int) -> type[Message] | None:
    return _BY_TYPE_ID.get(type_id)
