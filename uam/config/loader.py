"""YAML -> frozen UamConfig, with ``extends:``, ``--set KEY=VALUE`` and clear errors.

Every failure raises ConfigError whose message names the file (or the
``--set`` that caused it), the dotted key and, where one exists, the allowed
range or the allowed keys.
"""

from __future__ import annotations

import os
import typing
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import annotated_types
import yaml
from pydantic import BaseModel, ValidationError

from uam.config.schema import UamConfig

CONFIG_DIR_ENV = "UAM_CONFIG_DIR"
_MAX_EXTENDS_DEPTH = 8


def default_config_dir() -> Path:
    """config/ of this checkout, or $UAM_CONFIG_DIR (containers, installed copies)."""
    env = os.environ.get(CONFIG_DIR_ENV)
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "config"


def default_config_path() -> Path:
    return default_config_dir() / "sitl.yaml"


@dataclass(frozen=True)
class ConfigIssue:
    source: str  # a file path, or "--set key=value"
    key: str  # dotted key, "" for the whole document
    message: str

    def __str__(self) -> str:
        where = f"{self.source}: {self.key}" if self.key else self.source
        return f"{where}: {self.message}"


class ConfigError(ValueError):
    """The configuration cannot be used; ``issues`` lists every problem found."""

    def __init__(self, issues: Sequence[ConfigIssue]) -> None:
        self.issues = tuple(issues)
        lines = "\n  ".join(str(i) for i in self.issues)
        super().__init__(f"invalid configuration:\n  {lines}")


# ------------------------------------------------------------------ public
def load_config(path: str | os.PathLike[str] | None = None, overrides: Iterable[str] = ()) -> UamConfig:
    """Load ``path`` (default config/sitl.yaml), apply ``KEY=VALUE`` overrides, validate."""
    file_path = Path(path) if path is not None else default_config_path()
    data, origins = _read_with_extends(file_path, depth=0)
    for override in overrides:
        key, value = _parse_override(override)
        _set_dotted(data, key, value)
        origins[key] = f"--set {override}"
    return _validate(data, origins, default_source=str(file_path))


def config_from_mapping(data: Mapping[str, Any], source: str = "<mapping>") -> UamConfig:
    """Validate an in-memory mapping (tests, tools)."""
    return _validate(_deep_copy(data), {}, default_source=source)


def parse_overrides(pairs: Iterable[str]) -> dict[str, Any]:
    """``["a.b=1", "c=[1,2]"]`` -> ``{"a.b": 1, "c": [1, 2]}`` with YAML-typed values."""
    return dict(_parse_override(p) for p in pairs)


# ---------------------------------------------------------------- reading
def _read_yaml(file_path: Path) -> dict[str, Any]:
    if not file_path.is_file():
        raise ConfigError([ConfigIssue(str(file_path), "", "config file not found")])
    try:
        doc = yaml.safe_load(file_path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        raise ConfigError([ConfigIssue(str(file_path), "", f"not valid YAML{where}: {exc}")]) from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise ConfigError([ConfigIssue(str(file_path), "", f"top level must be a mapping, got {type(doc).__name__}")])
    return doc


def _read_with_extends(file_path: Path, depth: int) -> tuple[dict[str, Any], dict[str, str]]:
    if depth > _MAX_EXTENDS_DEPTH:
        raise ConfigError([ConfigIssue(str(file_path), "extends", f"more than {_MAX_EXTENDS_DEPTH} levels (a cycle?)")])
    doc = _read_yaml(file_path)
    base_name = doc.pop("extends", None)
    if base_name is None:
        data: dict[str, Any] = {}
        origins: dict[str, str] = {}
    else:
        if not isinstance(base_name, str):
            raise ConfigError([ConfigIssue(str(file_path), "extends", "must be a file name (string)")])
        data, origins = _read_with_extends((file_path.parent / base_name).resolve(), depth + 1)
    _merge(data, doc, origins, str(file_path), prefix="")
    return data, origins


def _merge(into: dict[str, Any], new: Mapping[str, Any], origins: dict[str, str], source: str, prefix: str) -> None:
    for key, value in new.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping):
            # Recurse so that every leaf remembers the file that set it.
            if not isinstance(into.get(key), dict):
                into[key] = {}
                origins[dotted] = source
            _merge(into[key], value, origins, source, prefix=f"{dotted}.")
        else:
            into[key] = _deep_copy(value)
            origins[dotted] = source


def _deep_copy(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _deep_copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_deep_copy(v) for v in value]
    return value


def _parse_override(pair: str) -> tuple[str, Any]:
    key, sep, raw = pair.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ConfigError([ConfigIssue(f"--set {pair}", key, "expected KEY=VALUE with a dotted KEY, e.g. scenario.seed=3")])
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        raise ConfigError([ConfigIssue(f"--set {pair}", key, f"value is not valid YAML: {exc}")]) from None
    return key, value


def _set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    node = data
    parts = key.split(".")
    for part in parts[:-1]:
        child = node.get(part)
        if not isinstance(child, dict):
            child = {}
            node[part] = child
        node = child
    node[parts[-1]] = value


# ------------------------------------------------------------- validation
def _validate(data: dict[str, Any], origins: Mapping[str, str], default_source: str) -> UamConfig:
    try:
        return UamConfig.model_validate(data)
    except ValidationError as exc:
        issues = [_issue_from_error(err, origins, default_source) for err in exc.errors()]
        raise ConfigError(issues) from None


def _issue_from_error(err: Mapping[str, Any], origins: Mapping[str, str], default_source: str) -> ConfigIssue:
    loc = tuple(err["loc"])
    dotted = ".".join(str(p) for p in loc)
    source = _origin_of(dotted, origins, default_source)
    kind = err["type"]
    if kind == "extra_forbidden":
        parent = _model_at(UamConfig, loc[:-1])
        allowed = ", ".join(sorted(parent.model_fields)) if parent else "?"
        return ConfigIssue(source, dotted, f"unknown key; allowed keys here: {allowed}")
    message = err["msg"]
    if kind == "missing" and loc and isinstance(loc[-1], int):
        return ConfigIssue(source, dotted, f"value number {loc[-1] + 1} is missing (the list is too short)")
    if kind == "value_error":  # a cross-field rule: its own message says what is wrong
        return ConfigIssue(source, dotted, message)
    allowed = _describe_allowed(loc)
    got = err.get("input")
    got_text = "" if isinstance(got, dict) else f"; got {got!r}"
    if allowed:
        message = f"{message} (allowed: {allowed}{got_text})"
    elif "input" in err and kind != "missing" and got_text:
        message = f"{message} ({got_text[2:]})"
    return ConfigIssue(source, dotted, message)


def _origin_of(dotted: str, origins: Mapping[str, str], default_source: str) -> str:
    # The longest prefix of the key that some file or --set defined.
    parts = dotted.split(".")
    for n in range(len(parts), 0, -1):
        src = origins.get(".".join(parts[:n]))
        if src is not None:
            return src
    return default_source


def _model_at(model: type[BaseModel], loc: Sequence[Any]) -> type[BaseModel] | None:
    current: Any = model
    for part in loc:
        if not (isinstance(current, type) and issubclass(current, BaseModel)):
            return None
        field = current.model_fields.get(str(part))
        if field is None:
            return None
        current = field.annotation
    return current if isinstance(current, type) and issubclass(current, BaseModel) else None


def _describe_allowed(loc: Sequence[Any]) -> str:
    """Human-readable range / choices of the field at ``loc``, or ''."""
    current: Any = UamConfig
    metadata: list[Any] = []
    for part in loc:
        metadata = []
        if isinstance(current, type) and issubclass(current, BaseModel):
            field = current.model_fields.get(str(part))
            if field is None:
                return ""
            metadata = list(field.metadata)
            current = field.annotation
        elif isinstance(part, int):
            args = [a for a in typing.get_args(_strip_optional(current)) if a is not Ellipsis]
            if not args:
                return ""
            current = args[min(part, len(args) - 1)]
        else:
            return ""
        current, extra = _unwrap_annotated(_strip_optional(current))
        metadata.extend(extra)
    return _format_constraints(current, metadata)


def _strip_optional(tp: Any) -> Any:
    args = typing.get_args(tp)
    if args and type(None) in args and typing.get_origin(tp) in (typing.Union, getattr(__import__("types"), "UnionType")):
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return rest[0]
    return tp


def _unwrap_annotated(tp: Any) -> tuple[Any, list[Any]]:
    found: list[Any] = []
    while typing.get_origin(tp) is typing.Annotated:
        args = typing.get_args(tp)
        tp = args[0]
        for meta in args[1:]:
            found.extend(getattr(meta, "metadata", [meta]))
    return tp, found


def _format_constraints(tp: Any, metadata: Sequence[Any]) -> str:
    if typing.get_origin(tp) is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    lo = hi = None
    lo_incl = hi_incl = True
    for meta in metadata:
        if isinstance(meta, annotated_types.Ge):
            lo, lo_incl = meta.ge, True
        elif isinstance(meta, annotated_types.Gt):
            lo, lo_incl = meta.gt, False
        elif isinstance(meta, annotated_types.Le):
            hi, hi_incl = meta.le, True
        elif isinstance(meta, annotated_types.Lt):
            hi, hi_incl = meta.lt, False
        elif hasattr(meta, "pattern") and getattr(meta, "pattern", None):
            return f"a string matching {meta.pattern}"
    if lo is None and hi is None:
        name = getattr(tp, "__name__", "")
        return f"a {name}" if name in ("float", "int", "bool", "str") else ""
    left = "" if lo is None else f"{lo} {'<=' if lo_incl else '<'} "
    right = "" if hi is None else f" {'<=' if hi_incl else '<'} {hi}"
    return f"{left}value{right}"
