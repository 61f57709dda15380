"""The intelligence file (``--intel``): reading it, checking its origin, and the prior it gives.

The file is JSON written by ``swarm world``: ``report_xy_m`` (T, 2) reported positions
(m, x east / y north from the SW corner), ``sigma_m``, ``age_s`` (report age at the UAVs'
entry), optional ``origin`` ``{lat0_deg, lon0_deg, alt0_m}`` (must equal the scenario's,
else a configuration error). Without ``--intel`` the prior is the uniform background.
Every problem is a :class:`protocol.config.ConfigError`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from autonomy.core.prediction import prior_from_report, spreads_from_report
from protocol.config import ConfigError
from protocol.mission import ScenarioConfig
from protocol.search import SearchConfig


def read_intel(path: str | Path | None) -> dict[str, Any]:
    """The intel file's JSON object (``{}`` without a path)."""
    if not path:
        return {}
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ConfigError(f"intel file {path}: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"intel file {path}: expected a JSON object")
    return data


def check_intel_origin(intel: dict[str, Any], origin: tuple[float, float, float]) -> None:
    """The area origin is the scenario's; an intel file that names another one was made
    for another area, and its report would be placed wrongly."""
    o = intel.get("origin")
    if o is None:
        return
    try:
        got = (float(o["lat0_deg"]), float(o["lon0_deg"]), float(o["alt0_m"]))
    except (KeyError, TypeError, ValueError):
        raise ConfigError(f"intel file: bad origin {o!r}") from None
    if any(abs(a - b) > 1e-9 for a, b in zip(got, origin, strict=True)):
        raise ConfigError(f"intel file: origin {got} differs from the scenario's "
                          f"origin_lat_deg/origin_lon_deg/origin_alt_m {origin}")


@dataclass(frozen=True)
class Prior:
    """What an intel report gives the map: the prior map ``p`` (nx, ny) and, for the
    ``targets`` belief, each reported target's spread ``spreads`` (T, nx, ny)."""

    p: np.ndarray
    spreads: np.ndarray | None


def prior_of(intel: dict[str, Any], shape: tuple[int, int], cell_m: float,
             cfg: SearchConfig) -> Prior | None:
    """The prior of an intel report (None without one: the uniform background)."""
    if not intel:
        return None
    try:
        xy = np.asarray(intel["report_xy_m"], dtype=np.float64).reshape(-1, 2)
        sigma = float(intel["sigma_m"])
        age = float(intel["age_s"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"intel file: needs report_xy_m, sigma_m, age_s ({exc})") from None
    spreads = (spreads_from_report(shape, cell_m, xy, sigma, age, cfg)
               if cfg.belief == "targets" else None)
    return Prior(prior_from_report(shape, cell_m, xy, sigma, age, cfg), spreads)


def load_prior(path: str | Path | None, scenario: ScenarioConfig,
               search: SearchConfig) -> Prior | None:
    """Read ``path``, check its origin against the scenario's and build the prior."""
    intel = read_intel(path)
    check_intel_origin(intel, scenario.origin)
    return prior_of(intel, scenario.shape, scenario.cell_m, search)
