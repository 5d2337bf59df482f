"""Hypothesis strategies that build any bridge.msgs message from its type hints."""

from __future__ import annotations

import enum
import types
import typing

import msgspec
from hypothesis import strategies as st

FINITE = st.floats(allow_nan=False, allow_infinity=False, width=64)


def _meta(extras: tuple) -> dict:
    out: dict = {}
    for m in extras:
        if isinstance(m, msgspec.Meta):
            for name in ("ge", "le", "min_length", "max_length"):
                value = getattr(m, name)
                if value is not None:
                    out[name] = value
    return out


def strategy_for(tp: typing.Any) -> st.SearchStrategy:
    meta: dict = {}
    if typing.get_origin(tp) is typing.Annotated:
        tp, *extras = typing.get_args(tp)
        meta = _meta(tuple(extras))
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return st.one_of(*(strategy_for(a) for a in typing.get_args(tp)))
    if tp is type(None):
        return st.none()
    if isinstance(tp, type) and issubclass(tp, msgspec.Struct):
        return struct_strategy(tp)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return st.sampled_from(list(tp))
    if tp is bool:
        return st.booleans()
    if tp is int:
        return st.integers(min_value=meta.get("ge", -(2**63)), max_value=meta.get("le", 2**63 - 1))
    if tp is float:
        return FINITE
    if tp is str:
        return st.text(min_size=meta.get("min_length", 0), max_size=meta.get("max_length", 40))
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return st.lists(strategy_for(args[0]), max_size=8).map(tuple)
        return st.tuples(*(strategy_for(a) for a in args))
    raise TypeError(f"no strategy for {tp!r}")


def struct_strategy(cls: type) -> st.SearchStrategy:
    hints = typing.get_type_hints(cls, include_extras=True)
    fields = msgspec.structs.fields(cls)
    return st.builds(cls, **{f.name: strategy_for(hints[f.name]) for f in fields})
