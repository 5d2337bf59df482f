"""MAVLink 2 message signing: sign outgoing frames, verify incoming ones. Pure.

Why not pymavlink's own verifier: pymavlink 2.4.50 ``MAVLink.check_signature``
stores a stream's timestamp BEFORE it checks the signature, so one forged frame
with a legitimate sender's ids and a far-future timestamp locks that sender out
(../shared/notes/mavlink-clients.md). Here the signature is verified first and
the stream timestamp only advances for frames whose signature is valid.

Signature = sha256(secret_key + frame[magic .. crc] + link_id + timestamp)[:6];
timestamp in 10 µs units since 2015-01-01 00:00 UTC, strictly increasing per
(link_id, sysid, compid) stream.
"""

from __future__ import annotations

import hashlib
import struct
import time
from collections.abc import Callable, Iterable

from bridge.framing import (
    IFLAG_SIGNED,
    MAGIC_V2,
    MSG_INFO,
    SIGNATURE_LEN,
    Frame,
    crc_of,
)

EPOCH_2015_S = 1420070400
# PX4 accepts these unsigned even when signing is enforced.
DEFAULT_ALLOWED_UNSIGNED = frozenset({0, 109, 246, 247})  # HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION
NEW_STREAM_MAX_AGE = 6_000_000  # 60 s in 10 µs units, as the MAVLink spec


def now_signing_timestamp() -> int:
    return int((time.time() - EPOCH_2015_S) * 100_000)


def key_from_hex(key_hex: str) -> bytes:
    key = bytes.fromhex(key_hex)
    if len(key) != 32:
        raise ValueError("a MAVLink signing key is 32 bytes (64 hex digits)")
    return key


class Signer:
    """Signs MAVLink 2 frames with one key and link id; the timestamp never goes backwards."""

    def __init__(self, key: bytes, link_id: int = 0, clock: Callable[[], int] = now_signing_timestamp) -> None:
        if len(key) != 32:
            raise ValueError("a MAVLink signing key is 32 bytes")
        self.key = key
        self.link_id = link_id & 0xFF
        self._clock = clock
        self.timestamp = 0
        self.signed = 0

    def observe(self, timestamp: int) -> None:
        """Never send a timestamp older than one we have accepted (MAVLink spec)."""
        self.timestamp = max(self.timestamp, timestamp)

    def sign(self, frame: bytes) -> bytes:
        """Sign an unsigned MAVLink 2 frame (header..crc) whose msgid is in the dialect."""
        if frame[0] != MAGIC_V2:
            raise ValueError("only MAVLink 2 frames can be signed")
        if frame[2] & IFLAG_SIGNED:
            raise ValueError("frame is already signed")
        msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        info = MSG_INFO.get(msgid)
        if info is None:
            raise ValueError(f"msgid {msgid} is not in the dialect: cannot recompute its CRC")
        plen = frame[1]
        body = bytearray(frame[: 10 + plen])
        body[2] |= IFLAG_SIGNED
        crc = crc_of(body[1:], info[0])
        body += struct.pack("<H", crc)
        self.timestamp = max(self.timestamp + 1, self._clock())
        body.append(self.link_id)
        body += struct.pack("<Q", self.timestamp)[:6]
        body += hashlib.sha256(self.key + bytes(body)).digest()[:6]
        self.signed += 1
        return bytes(body)


class Verifier:
    """Accepts a frame only if correctly signed with a fresh timestamp, or unsigned and allowed."""

    def __init__(self, key: bytes, allowed_unsigned: Iterable[int] = DEFAULT_ALLOWED_UNSIGNED,
                 clock: Callable[[], int] = now_signing_timestamp,
                 stream_timestamps: dict[tuple[int, int, int], int] | None = None) -> None:
        self.key = key
        self.allowed_unsigned = frozenset(allowed_unsigned)
        self._clock = clock
        # Pass one table to several verifiers (one per link, for their counters): a frame accepted
        # on one link is then a replay on every other, as a MAVLink system keeps one table.
        self.stream_timestamps: dict[tuple[int, int, int], int] = {} if stream_timestamps is None else stream_timestamps
        self.accepted = 0
        self.unsigned_accepted = 0
        self.rejected_unsigned = 0
        self.rejected_signature = 0
        self.rejected_timestamp = 0
        self.last_reason = ""

    def verify(self, frame: Frame) -> bool:
        if not frame.signed:
            if frame.msgid in self.allowed_unsigned:
                self.unsigned_accepted += 1
                return True
            self.rejected_unsigned += 1
            self.last_reason = f"unsigned msgid {frame.msgid}"
            return False
        raw = frame.raw
        # 1. the signature, before anything is stored
        if hashlib.sha256(self.key + raw[:-6]).digest()[:6] != raw[-6:]:
            self.rejected_signature += 1
            self.last_reason = "bad signature"
            return False
        # 2. the timestamp
        link_id = raw[-SIGNATURE_LEN]
        ts = int.from_bytes(raw[-12:-6], "little")
        stream = (link_id, frame.sysid, frame.compid)
        last = self.stream_timestamps.get(stream)
        if last is not None:
            if ts <= last:
                self.rejected_timestamp += 1
                self.last_reason = "old or replayed timestamp"
                return False
        elif ts + NEW_STREAM_MAX_AGE < self._clock():
            self.rejected_timestamp += 1
            self.last_reason = "new stream with a timestamp older than 60 s"
            return False
        # 3. only a genuine frame advances the stream
        self.stream_timestamps[stream] = ts
        self.accepted += 1
        return True

    @staticmethod
    def timestamp_of(frame: Frame) -> int:
        return int.from_bytes(frame.raw[-12:-6], "little") if frame.signed else 0
