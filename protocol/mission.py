"""The mission every process shares: the scenario (area, targets, report, UAVs), its step.

The benchmark scenario of §5 is one typed config, :class:`ScenarioConfig`.

A scenario file is TOML with a ``[scenario]`` table (fields of :class:`ScenarioConfig`)
an optional ``[search]`` table of :class:`protocol.search.SearchConfig` overrides and
an optional ``[agent]`` table of :class:`autonomy.agent.config.AgentConfig` overrides that
belong to the area (an acceptance radius that fits its cells)::

    [scenario]
    grid = [80, 80]
    n_targets = 10

    [search]
    horizon = 6

    [agent]
    acceptance_radius_m = 40.0

Bundled scenarios live in ``protocol/scenarios/*.toml`` (``paper`` = the bench defaults,
``small`` = a seconds-long world for tests) and are read with :mod:`importlib.resources`.

UAV entry (the paper: "enter the bottom edge of the search area"): the area is split
into ``n_uavs`` equal vertical strips of columns, ``[floor(i nx / n), floor((i+1) nx / n))``
for UAV ``i``; UAV ``i`` enters at the bottom edge (``iy = 0``) in the middle column of its
strip, heading north (see :func:`entry_cells`). The same strips are the lawnmower's.

Geodetic anchor: ``origin_lat_deg``, ``origin_lon_deg``, ``origin_alt_m`` place the south-west
corner of cell ``(0, 0)`` (:meth:`ScenarioConfig.area_frame`). It is the one place the
origin is defined: the world, the vehicles' homes (the launcher) and the agents all read it
from the scenario file every process of a run loads.
"""

from __future__ import annotations

import importlib.resources
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.area import SearchArea, load_geojson
from protocol.config import ConfigError, doc, load, read_toml
from protocol.errors import ScenarioError
from protocol.geodesy import AreaFrame
from protocol.search import SearchConfig


@dataclass(frozen=True)
class ScenarioConfig:
    """Ground truth of one benchmark world (defaults: the paper's §5 set-up)."""

    grid: tuple[int, int] = field(
        default=(80, 80), metadata=doc("grid shape (nx east, ny north)", "cells", lo=4, hi=1000)
    )
    cell_m: float = field(
        default=1000.0, metadata=doc("cell edge length (the sensor's R_s)", "m", lo=1.0)
    )
    n_targets: int = field(default=10, metadata=doc("number of moving targets", "", lo=1))
    n_uavs: int = field(default=3, metadata=doc("number of UAVs", "", lo=1, hi=64))
    uav_speed_mps: float = field(
        default=40.0,
        metadata=doc("UAV ground speed; one decision step = one cell", "m/s", lo=1.0),
    )
    target_speed_min_mps: float = field(
        default=3.0, metadata=doc("slowest target speed (uniform draw)", "m/s", lo=0.0)
    )
    target_speed_max_mps: float = field(
        default=5.0, metadata=doc("fastest target speed (uniform draw)", "m/s", lo=0.0)
    )
    heading_change_mean_s: float = field(
        default=600.0,
        metadata=doc("mean time between target heading changes (Poisson)", "s", lo=0.0,
                     lo_open=True),
    )
    heading_change_max_deg: float = field(
        default=180.0,
        metadata=doc("heading change drawn uniform in [-max, max]", "deg", lo=0.0, hi=180.0),
    )
    report_sigma_m: float = field(
        default=2000.0, metadata=doc("std of the prior report's position error", "m", lo=0.0)
    )
    report_age_s: float = field(
        default=1800.0,
        metadata=doc("Delta-T between the report (t0) and the UAVs' entry", "s", lo=0.0),
    )
    steps: int = field(default=1000, metadata=doc("decision steps per run", "", lo=1))
    p_d: float = field(
        default=0.9, metadata=doc("sensor detection probability", "", lo=0.0, hi=1.0)
    )
    p_f: float = field(
        default=0.05, metadata=doc("sensor false-alarm probability", "", lo=0.0, hi=1.0)
    )
    footprint_radius_cells: int = field(
        default=0,
        metadata=doc("sensor footprint half-width; 0 = one cell (§2.1)", "cells", lo=0, hi=10),
    )
    # The area's geodetic anchor: every process (world, vehicles' homes, agents) places
    # cell (0, 0)'s south-west corner here. Default: ArduPilot SITL's CMAC field.
    origin_lat_deg: float = field(
        default=-35.3632621,
        metadata=doc("latitude of the area's south-west corner (WGS-84)", "deg", lo=-85.0,
                     hi=85.0),
    )
    origin_lon_deg: float = field(
        default=149.1652374,
        metadata=doc("longitude of the area's south-west corner (WGS-84)", "deg", lo=-180.0,
                     hi=180.0),
    )
    origin_alt_m: float = field(
        default=584.0,
        metadata=doc("altitude of the area origin (and the vehicles' homes) above the WGS-84 "
                     "ellipsoid", "m", lo=-1000.0, hi=100000.0),
    )

    area_geojson: str = field(
        default="",
        metadata=doc("GeoJSON file of the search area inside the grid (polygons, no-fly "
                     "zones: protocol.area); '' = the whole grid; a relative path is from the "
                     "working directory", ""),
    )

    def search_area(self) -> SearchArea | None:
        """The search area of ``area_geojson`` (None: the whole grid); ConfigError naming
        the field if the file is unreadable or the area is refused on this grid."""
        if not self.area_geojson:
            return None
        try:
            area = load_geojson(self.area_geojson)
        except ConfigError as exc:
            raise ConfigError(f"area_geojson: {exc}") from None
        why = area.check(self.area_frame())
        if why:
            raise ConfigError(f"area_geojson: {self.area_geojson}: search area refused: {why}")
        return area

    def check(self) -> None:
        """Cross-field checks (called by :func:`protocol.config.load`)."""
        if self.target_speed_max_mps < self.target_speed_min_mps:
            raise ConfigError(
                "target_speed_max_mps: must be >= target_speed_min_mps "
                f"({self.target_speed_max_mps} < {self.target_speed_min_mps})"
            )
        if self.p_d <= self.p_f:
            raise ConfigError(f"p_d: {self.p_d} must exceed p_f ({self.p_f})")
        if self.n_uavs > self.grid[0]:
            raise ConfigError(
                f"n_uavs: {self.n_uavs} UAVs do not fit on a {self.grid[0]}-cell edge"
            )

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.grid[0]), int(self.grid[1]))

    @property
    def step_s(self) -> float:
        """Duration of one decision step: one cell at the UAV's speed."""
        return self.cell_m / self.uav_speed_mps

    @property
    def area_m(self) -> tuple[float, float]:
        """Area extent (width east, height north) in metres."""
        return (self.shape[0] * self.cell_m, self.shape[1] * self.cell_m)

    @property
    def origin(self) -> tuple[float, float, float]:
        """``(lat_deg, lon_deg, alt_m)`` of the area's south-west corner."""
        return (self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m)

    def area_frame(self) -> AreaFrame:
        """The scenario's :class:`protocol.geodesy.AreaFrame` anchored at its origin."""
        return AreaFrame(self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m,
                         self.cell_m, self.shape)

    def search_overrides(self) -> dict[str, Any]:
        """The SearchConfig fields fixed by the scenario's sensor (belief = truth)."""
        return {
            "p_d": self.p_d,
            "p_f": self.p_f,
            "footprint_radius_cells": self.footprint_radius_cells,
        }


def decision_step(sim_time_s: float, step_s: float) -> int:
    """The decision step a sim time falls in: ``floor(sim_time_s / step_s)``.

    The one definition for every process (world, agents, launcher). The 1e-9 step of slack
    makes ``decision_step(k * step_s, step_s) == k`` even when ``k * step_s`` rounds just
    below the boundary (step_s is not always a binary fraction).
    """
    return int(math.floor(sim_time_s / step_s + 1e-9))


def strips(nx: int, n_uavs: int) -> list[tuple[int, int]]:
    """Equal vertical strips ``[(a, b), ...]`` of columns, one per UAV, west to east."""
    return [((i * nx) // n_uavs, ((i + 1) * nx) // n_uavs) for i in range(n_uavs)]


def entry_cells(scenario: ScenarioConfig) -> NDArray[np.int64]:
    """Entry cell of each UAV, shape ``(n_uavs, 2)``: bottom edge, middle of its strip.

    Every UAV enters heading north (heading 0).
    """
    out = [((a + b - 1) // 2, 0) for a, b in strips(scenario.shape[0], scenario.n_uavs)]
    return np.asarray(out, dtype=np.int64)


def _scenario_text_path(name_or_path: str | Path) -> tuple[dict[str, Any], str]:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.exists():
            raise ScenarioError(f"scenario file {p} does not exist")
        return read_toml(p), str(p)
    name = str(name_or_path)
    res = importlib.resources.files("protocol").joinpath("scenarios", f"{name}.toml")
    if not res.is_file():
        known = sorted(
            r.name.removesuffix(".toml")
            for r in importlib.resources.files("protocol").joinpath("scenarios").iterdir()
            if r.name.endswith(".toml")
        )
        raise ScenarioError(f"unknown scenario {name!r}; bundled: {known} (or give a .toml path)")

    try:
        return tomllib.loads(res.read_text(encoding="utf-8")), f"protocol/scenarios/{name}.toml"
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario {name}: {exc}") from None


#: the tables a scenario file may hold
TABLES = ("scenario", "search", "agent")


def load_scenario_file(
    name_or_path: str | Path = "paper",
    overrides: Mapping[str, Any] | None = None,
) -> tuple[ScenarioConfig, dict[str, Any]]:
    """Load a scenario by bundled name or TOML path.

    Returns the :class:`ScenarioConfig` (with ``overrides`` applied to its table) and the
    raw ``[search]`` override table (possibly empty), to be applied to SearchConfig.
    Raises :class:`ScenarioError` for a missing file, :class:`ConfigError` for bad values.
    """
    data, where = _scenario_text_path(name_or_path)
    unknown = sorted(set(data) - set(TABLES))
    if unknown:
        raise ConfigError(f"{where}: unknown table(s) {unknown}; known: {list(TABLES)}")
    scenario = load(ScenarioConfig, dict(data.get("scenario", {})), overrides)
    search = dict(data.get("search", {}))
    return scenario, search


def scenario_agent_table(name_or_path: str | Path) -> dict[str, Any]:
    """The scenario file's raw ``[agent]`` table (possibly empty): AgentConfig overrides
    that belong to the area, applied before ``--config`` and ``--agent-set``."""
    return dict(_scenario_text_path(name_or_path)[0].get("agent", {}))


def load_scenario(
    name_or_path: str | Path = "paper", overrides: Mapping[str, Any] | None = None
) -> ScenarioConfig:
    """Just the :class:`ScenarioConfig` of a bundled scenario name or a TOML file."""
    return load_scenario_file(name_or_path, overrides)[0]


def resolve_search(
    scenario: ScenarioConfig,
    file_search: Mapping[str, Any] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> SearchConfig:
    """SearchConfig for a scenario: its sensor (p_d, p_f, footprint), then the scenario
    file's ``[search]`` table, then ``overrides`` (``--set``); later wins.
    """
    data: dict[str, Any] = dict(scenario.search_overrides())
    data.update(file_search or {})
    return load(SearchConfig, data, overrides)
