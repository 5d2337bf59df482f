"""Encode/decode cost of every Zenoh message type (µs per message, median of repeats).

Run: python bench/codec.py [--repeats 7] [--number 20000]
Last line: {"bench": "codec", ...} with per-type medians.
"""

from __future__ import annotations

import argparse
import enum
import json
import statistics
import sys
import timeit
import types
import typing
from pathlib import Path

import msgspec

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bridge.msgs import ALL_MESSAGE_TYPES, decode, encode  # noqa: E402


def typical_value(tp: typing.Any) -> typing.Any:
    """A representative (non-default-looking) value of a field type, within its constraints."""
    upper = None
    if typing.get_origin(tp) is typing.Annotated:
        tp, *extras = typing.get_args(tp)
        upper = next((m.le for m in extras if isinstance(m, msgspec.Meta) and m.le is not None), None)
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return typical_value(args[0])
    if isinstance(tp, type) and issubclass(tp, msgspec.Struct):
        return typical_message(tp)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return list(tp)[-1]
    if tp is bool:
        return True
    if tp is int:
        return 123_456_789 if upper is None else upper
    if tp is float:
        return 0.123456789
    if tp is str:
        return "AUTO.LOITER"
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(typical_value(args[0]) for _ in range(4))
        return tuple(typical_value(a) for a in args)
    raise TypeError(tp)


def typical_message(cls):
    hints = typing.get_type_hints(cls, include_extras=True)
    return cls(**{f.name: typical_value(hints[f.name]) for f in msgspec.structs.fields(cls)})


def main(repeats: int, number: int) -> dict:
    results = {}
    print(f"{'message':24s} {'bytes':>6s} {'encode_us':>10s} {'decode_us':>10s}")
    for cls in ALL_MESSAGE_TYPES:
        msg = typical_message(cls)
        payload = encode(msg)
        enc = [t / number * 1e6 for t in timeit.repeat(lambda: encode(msg), number=number, repeat=repeats)]
        dec = [t / number * 1e6 for t in timeit.repeat(lambda: decode(cls, payload), number=number, repeat=repeats)]
        e, d = statistics.median(enc), statistics.median(dec)
        results[cls.__name__] = {"bytes": len(payload), "encode_us": round(e, 3), "decode_us": round(d, 3)}
        print(f"{cls.__name__:24s} {len(payload):6d} {e:10.3f} {d:10.3f}")
    worst_enc = max(r["encode_us"] for r in results.values())
    worst_dec = max(r["decode_us"] for r in results.values())
    print(f"worst: encode {worst_enc:.3f} µs, decode {worst_dec:.3f} µs")
    return {"bench": "codec", "worst_encode_us": worst_enc, "worst_decode_us": worst_dec, "per_type": results}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--number", type=int, default=20000)
    args = parser.parse_args()
    print(json.dumps(main(args.repeats, args.number)))
