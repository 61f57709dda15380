"""Typed component configuration: dataclasses loaded from TOML, overridden by flags.

Every component has one frozen dataclass. Each field carries its meaning,
unit and valid range in ``dataclasses.field(metadata=...)``::

    @dataclass(frozen=True)
    class VehicleConfig:
        speed_mps: float = field(default=40.0, metadata=doc("cruise airspeed", "m/s", lo=1))

:func:`load` builds an instance from a TOML table (or file) plus ``key=value``
overrides and fails fast with :class:`ConfigError` naming the offending field.
:func:`add_set_argument` gives every command the same ``--<component>-set`` flags.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import tomllib
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from protocol.errors import ConfigError

__all__ = ["SET_FLAGS", "ConfigError", "add_set_argument", "describe", "doc", "from_dict", "load",
           "parse_overrides", "read_toml", "set_overrides", "to_dict", "validate"]

T = TypeVar("T")


def doc(
    meaning: str,
    unit: str = "",
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple[Any, ...] | None = None,
) -> dict[str, Any]:
    """Metadata for a config field: meaning, unit and the valid range."""
    return {
        "meaning": meaning,
        "unit": unit,
        "lo": lo,
        "hi": hi,
        "lo_open": lo_open,
        "hi_open": hi_open,
        "choices": choices,
    }


def _coerce(name: str, tp: Any, value: Any) -> Any:
    origin = typing.get_origin(tp)
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(name, a, value)
            except ConfigError:
                continue
        raise ConfigError(f"{name}: {value!r} is not a valid {tp}")
    if origin in (tuple, list):
        if isinstance(value, str):
            value = [v for v in value.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{name}: expected a list, got {value!r}")
        args = typing.get_args(tp)
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(name, args[0], v) for v in value)
        if origin is tuple and args:
            if len(args) != len(value):
                raise ConfigError(f"{name}: expected {len(args)} values, got {len(value)}")
            return tuple(_coerce(name, a, v) for a, v in zip(args, value, strict=True))
        return origin(value)
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("1", "true", "yes", "on"):
            return True
        if isinstance(value, str) and value.lower() in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"{name}: expected true/false, got {value!r}")
    if tp is int:
        if isinstance(value, bool):
            raise ConfigError(f"{name}: expected an integer, got {value!r}")
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            try:
                return int(value, 0)
            except ValueError:
                pass
        raise ConfigError(f"{name}: expected an integer, got {value!r}")
    if tp is float:
        if isinstance(value, bool):
            raise ConfigError(f"{name}: expected a number, got {value!r}")
        try:
            out = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{name}: expected a number, got {value!r}") from None
        if math.isnan(out):
            raise ConfigError(f"{name}: NaN is not allowed")
        return out
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name}: expected a string, got {value!r}")
        return value
    return value


def _check_range(name: str, md: Mapping[str, Any], value: Any) -> None:
    choices = md.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{name}: {value!r} is not one of {list(choices)}")
    vals = value if isinstance(value, tuple) else (value,)
    for v in vals:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        lo, hi = md.get("lo"), md.get("hi")
        unit = f" {md.get('unit')}" if md.get("unit") else ""
        if lo is not None and (v < lo or (md.get("lo_open") and v == lo)):
            op = ">" if md.get("lo_open") else ">="
            raise ConfigError(f"{name}: {v!r}{unit} is out of range (must be {op} {lo})")
        if hi is not None and (v > hi or (md.get("hi_open") and v == hi)):
            op = "<" if md.get("hi_open") else "<="
            raise ConfigError(f"{name}: {v!r}{unit} is out of range (must be {op} {hi})")
        if isinstance(v, float) and math.isinf(v) and lo is None and hi is None:
            raise ConfigError(f"{name}: infinite values are not allowed")


def validate(obj: Any) -> None:
    """Check every field of a config dataclass instance against its metadata."""
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            validate(value)
            continue
        coerced = _coerce(f.name, hints[f.name], value)
        _check_range(f.name, f.metadata, coerced)


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """Parse ``["a=1", "b.c=x"]`` (as from repeated ``--set``) into a nested dict."""
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not of the form key=value")
        key, value = item.split("=", 1)
        parts = key.strip().split(".")
        d = out
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = value.strip()
    return out


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(dict(out[k]), v)
        else:
            out[k] = v
    return out


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, turning parse errors into :class:`ConfigError`."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file {p} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {p}: {exc}") from None


def from_dict(cls: type[T], data: Mapping[str, Any], *, where: str = "") -> T:
    """Build and validate ``cls`` from a mapping; unknown keys are an error."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where or cls.__name__}: expected a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ConfigError(
            f"{where or cls.__name__}: unknown field(s) {unknown}; known: {sorted(names)}"
        )
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        full = f"{where}.{key}" if where else key
        tp = hints[key]
        if dataclasses.is_dataclass(tp):
            kwargs[key] = from_dict(tp, value, where=full)  # type: ignore[arg-type]
            continue
        coerced = _coerce(full, tp, value)
        _check_range(full, names[key].metadata, coerced)
        kwargs[key] = coerced
    try:
        obj = cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where or cls.__name__}: {exc}") from None
    validate(obj)
    post = getattr(obj, "check", None)
    if callable(post):
        post()
    return obj


def load(
    cls: type[T],
    toml: str | Path | Mapping[str, Any] | None = None,
    overrides: Mapping[str, Any] | None = None,
    *,
    section: str | None = None,
) -> T:
    """Load ``cls`` from a TOML file or table, then apply ``overrides``.

    ``section`` picks a sub-table of the file (for a scenario file holding
    several components' tables).
    """
    data: dict[str, Any] = {}
    if toml is not None:
        data = read_toml(toml) if isinstance(toml, (str, Path)) else dict(toml)
        if section is not None:
            data = dict(data.get(section, {}))
    data = _merge(data, overrides or {})
    return from_dict(cls, data)


def describe(cls: type) -> list[tuple[str, Any, str, str]]:
    """(name, default, unit, meaning) for each field, for docs and ``--help``."""
    rows = []
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else None
        rows.append((f.name, default, f.metadata.get("unit", ""), f.metadata.get("meaning", "")))
    return rows


def to_dict(obj: Any) -> dict[str, Any]:
    """The resolved configuration as plain data (for JSON reports)."""
    return dataclasses.asdict(obj)


# --- command-line flags --------------------------------------------------------------------

#: the ``--<component>-set KEY=VALUE`` flags and the config each one overrides; a flag of
#: this table means the same on every command that has it
SET_FLAGS: dict[str, str] = {
    "search": "SearchConfig (the search method's coefficients)",
    "scenario": "ScenarioConfig (the mission: area, targets, UAVs)",
    "agent": "AgentConfig (the agent process)",
    "vehicle": "VehicleConfig (the vehicle simulator)",
    "world": "WorldConfig (the world process)",
}


def add_set_argument(parser: argparse.ArgumentParser, component: str) -> None:
    """Add ``--<component>-set KEY=VALUE`` (repeatable) for one of :data:`SET_FLAGS`."""
    if component not in SET_FLAGS:
        raise ConfigError(f"no --{component}-set flag; known: {sorted(SET_FLAGS)}")
    parser.add_argument(f"--{component}-set", action="append", default=[], metavar="KEY=VALUE",
                        help=f"override a field of {SET_FLAGS[component]} (repeatable)")


def set_overrides(args: argparse.Namespace, component: str) -> dict[str, Any]:
    """The parsed ``--<component>-set`` overrides of ``args`` (``{}`` when absent)."""
    return parse_overrides(getattr(args, f"{component}_set", None))
