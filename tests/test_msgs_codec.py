"""The Zenoh message contract: round trips, versioning, and hostile payloads."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge import msgs
from bridge.msgs import ALL_MESSAGE_TYPES, MessageDecodeError, decode, decode_any, encode
from tests.msg_strategies import struct_strategy


@pytest.mark.parametrize("cls", ALL_MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_every_message_type_round_trips(cls):
    @settings(max_examples=60, deadline=None)
    @given(struct_strategy(cls))
    def check(msg):
        assert decode(cls, encode(msg)) == msg
        assert decode_any(encode(msg)) == msg

    check()


def test_type_ids_are_unique_and_every_type_has_t_us_and_seq():
    ids = [cls.TYPE_ID for cls in ALL_MESSAGE_TYPES]
    assert len(ids) == len(set(ids))
    for cls in ALL_MESSAGE_TYPES:
        names = cls.__struct_fields__
        assert names[:2] == ("t_us", "seq"), cls.__name__
        assert cls.VERSION >= 1


def _mocap(**kw):
    base = dict(
        t_us=10, seq=1, pos_enu_m=(1.0, 2.0, 3.0), vel_enu_mps=(0.0, 0.0, 0.0),
        q_enu_flu_wxyz=(1.0, 0.0, 0.0, 0.0), valid=True,
    )
    base.update(kw)
    return msgs.MocapSample(**base)


def test_nan_survives_the_codec_so_consumers_can_count_it():
    # The codec carries values; refusing NaN is the consumer's job (it counts them).
    out = decode(msgs.MocapSample, encode(_mocap(pos_enu_m=(math.nan, 0.0, 0.0))))
    assert math.isnan(out.pos_enu_m[0])


def test_wrong_version_is_refused_with_a_clear_message():
    data = bytearray(encode(_mocap()))
    data[3] = msgs.MocapSample.VERSION + 1
    with pytest.raises(MessageDecodeError, match=r"version 2 received, this build speaks version 1"):
        decode(msgs.MocapSample, bytes(data))


def test_wrong_type_is_refused_naming_both_types():
    payload = encode(msgs.Clock(t_us=1, seq=0, pacing=msgs.Pacing.LOCKSTEP, speed_factor=1.0))
    with pytest.raises(MessageDecodeError, match=r"holds Clock, not MocapSample"):
        decode(msgs.MocapSample, payload)


@pytest.mark.parametrize("cut", [0, 1, 3, 4, 10, -1])
def test_truncated_payload_is_refused(cut):
    payload = encode(_mocap())
    with pytest.raises(MessageDecodeError):
        decode(msgs.MocapSample, payload[:cut])


def test_wrong_vector_length_is_refused():
    import msgspec

    body = msgspec.msgpack.encode([1, 2, [1.0, 2.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], True, 0.0])
    payload = b"UM" + bytes((msgs.MocapSample.TYPE_ID, msgs.MocapSample.VERSION)) + body
    with pytest.raises(MessageDecodeError, match=r"length 3"):
        decode(msgs.MocapSample, payload)


def test_negative_time_is_refused():
    import msgspec

    body = msgspec.msgpack.encode([-5, 0, "hello"])
    payload = b"UM" + bytes((msgs.StatusText.TYPE_ID, 1)) + body
    with pytest.raises(MessageDecodeError):
        decode(msgs.StatusText, payload)


def test_ten_thousand_random_payloads_raise_only_the_typed_error():
    rng = random.Random(1234)
    valid_headers = [b"UM" + bytes((c.TYPE_ID, c.VERSION)) for c in ALL_MESSAGE_TYPES]
    samples = [encode(_mocap())]
    outcomes = {"decoded": 0, "refused": 0}
    for i in range(10_000):
        kind = i % 3
        if kind == 0:  # pure garbage
            data = bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 80)))
        elif kind == 1:  # a valid header with a garbage body
            data = rng.choice(valid_headers) + bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 80)))
        else:  # a valid message with flipped bytes
            data = bytearray(rng.choice(samples))
            for _ in range(rng.randrange(1, 4)):
                data[rng.randrange(len(data))] = rng.getrandbits(8)
            data = bytes(data)
        cls = rng.choice(ALL_MESSAGE_TYPES)
        for decoder in (lambda d: decode(cls, d), decode_any):
            try:
                decoder(data)
                outcomes["decoded"] += 1
            except MessageDecodeError:
                outcomes["refused"] += 1
    # Everything that was not refused decoded into a valid typed message; nothing else escaped.
    assert outcomes["refused"] > 15_000


@given(st.binary(max_size=200))
@settings(max_examples=500, deadline=None)
def test_decode_any_never_raises_anything_but_the_typed_error(data):
    try:
        decode_any(data)
    except MessageDecodeError:
        pass


def test_encode_refuses_an_unregistered_type():
    class NotAMessage(msgs.Message, frozen=True, array_like=True):
        t_us: int
        seq: int

    with pytest.raises(TypeError):
        encode(NotAMessage(t_us=0, seq=0))
