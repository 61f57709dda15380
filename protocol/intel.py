"""The intelligence report a mission starts from: reported target positions, their error, age.

:class:`IntelReport` is the prior every agent of a mission builds its map from (the paper's
report at ``t0``, ``age_s`` before the UAVs enter). It travels as a JSON file (``--intel
FILE.json``: :func:`read_intel_file`, :meth:`IntelReport.to_dict`) or as the ``[intel]`` table
of a mission file (:mod:`protocol.mission`). Both carry the same fields:

| field | meaning |
|---|---|
| ``report_xy_m`` | ``(T, 2)`` reported positions, metres east / north of the area's SW corner |
| ``sigma_m`` | the reports' 1-sigma position error (m) |
| ``age_s`` | the report's age when the UAVs enter (s) |
| ``origin`` | optional ``{lat0_deg, lon0_deg, alt0_m}``: the area origin it was made for |
| ``seed`` | optional: the simulation seed that drew it (a simulated mission) |

Every problem is a :class:`protocol.errors.ConfigError` naming the field.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.errors import ConfigError
from protocol.jsonfile import write_json

#: the decimals positions are kept to (mm): the file and the mission table hold the same numbers
XY_DECIMALS = 3


@dataclass(frozen=True, eq=False)
class IntelReport:
    """A prior intelligence report (see the module docstring for the fields)."""

    report_xy_m: NDArray[np.float64]  # (T, 2) east, north of the area's SW corner, m
    sigma_m: float
    age_s: float
    origin: tuple[float, float, float] | None = None  # (lat_deg, lon_deg, alt_m)
    seed: int | None = None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, IntelReport):
            return NotImplemented
        return (np.array_equal(self.report_xy_m, other.report_xy_m)
                and (self.sigma_m, self.age_s, self.origin, self.seed)
                == (other.sigma_m, other.age_s, other.origin, other.seed))

    __hash__ = None  # type: ignore[assignment]

    @classmethod
    def of(cls, report_xy_m: Any, sigma_m: float, age_s: float, *,
           origin: tuple[float, float, float] | None = None,
           seed: int | None = None) -> IntelReport:
        """A report from raw positions, rounded to :data:`XY_DECIMALS` (so that the JSON
        file, the mission table and this object hold the same numbers)."""
        xy = np.asarray(report_xy_m, dtype=np.float64).reshape(-1, 2).round(XY_DECIMALS)
        return cls(xy, float(sigma_m), float(age_s), origin, seed)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON or TOML)."""
        out: dict[str, Any] = {
            "report_xy_m": self.report_xy_m.tolist(),
            "sigma_m": self.sigma_m,
            "age_s": self.age_s,
        }
        if self.origin is not None:
            lat, lon, alt = self.origin
            out["origin"] = {"lat0_deg": lat, "lon0_deg": lon, "alt0_m": alt}
        if self.seed is not None:
            out["seed"] = self.seed
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "intel") -> IntelReport:
        """Parse :meth:`to_dict`'s data; ``ConfigError`` naming the field."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
        try:
            xy = np.asarray(data["report_xy_m"], dtype=np.float64)
        except KeyError:
            raise ConfigError(f"{where}.report_xy_m: missing") from None
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where}.report_xy_m: not a list of [x, y] ({exc})") from None
        if xy.size == 0:
            xy = xy.reshape(0, 2)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ConfigError(f"{where}.report_xy_m: expected [[x, y], ...], got shape "
                              f"{list(xy.shape)}")
        if not np.all(np.isfinite(xy)):
            raise ConfigError(f"{where}.report_xy_m: not finite")
        sigma = _number(data, "sigma_m", where, lo=0.0)
        age = _number(data, "age_s", where, lo=0.0)
        origin = None
        if "origin" in data:
            o = data["origin"]
            try:
                origin = (float(o["lat0_deg"]), float(o["lon0_deg"]), float(o["alt0_m"]))
            except (KeyError, TypeError, ValueError):
                raise ConfigError(f"{where}.origin: expected {{lat0_deg, lon0_deg, alt0_m}}, "
                                  f"got {o!r}") from None
        seed = data.get("seed")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise ConfigError(f"{where}.seed: expected an integer, got {seed!r}")
        unknown = sorted(set(data) - {"report_xy_m", "sigma_m", "age_s", "origin", "seed"})
        if unknown:
            raise ConfigError(f"{where}: unknown field(s) {unknown}")
        return cls(xy, sigma, age, origin, seed)

    def check_origin(self, origin: tuple[float, float, float]) -> None:
        """An intel report made for another area origin would place its reports wrongly:
        ``ConfigError`` when its origin differs from ``origin``."""
        if self.origin is None:
            return
        if any(abs(a - b) > 1e-9 for a, b in zip(self.origin, origin, strict=True)):
            raise ConfigError(f"intel: origin {self.origin} differs from the scenario's "
                              f"origin_lat_deg/origin_lon_deg/origin_alt_m {origin}")

    def write_json(self, path: str | Path) -> None:
        """Write the report as a JSON file (the ``--intel`` format), atomically."""
        write_json(path, self.to_dict())


def _number(data: Mapping[str, Any], key: str, where: str, *, lo: float) -> float:
    try:
        v = float(data[key])
    except KeyError:
        raise ConfigError(f"{where}.{key}: missing") from None
    except (TypeError, ValueError):
        raise ConfigError(f"{where}.{key}: expected a number, got {data[key]!r}") from None
    if not math.isfinite(v) or v < lo:
        raise ConfigError(f"{where}.{key}: {v} must be a finite number >= {lo}")
    return v


def read_intel_file(path: str | Path) -> IntelReport:
    """Read an ``--intel`` JSON file; ``ConfigError`` naming the file and the field."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ConfigError(f"intel file {path}: {exc}") from None
    return IntelReport.from_dict(data, where=f"intel file {path}")
