"""The mission every process of a swarm shares, resolved once: :func:`resolve_mission`.

A :class:`Mission` is the scenario (:class:`ScenarioConfig`: area, cells, targets, sensor,
UAVs, steps), the search method's coefficients (:class:`protocol.search.SearchConfig`), the
agent settings that belong to the area (:class:`AreaAgentConfig`: the acceptance radius),
the prior intelligence report (:class:`protocol.intel.IntelReport`) and the search area.
Every command builds it with :func:`resolve_mission` from the same inputs (bundled name or
file, ``--scenario-set``, ``--search-set``, ``--agent-set``, ``--area``, ``--intel``), so a
flag means the same everywhere and a bad value fails at once naming the field. The launcher
writes the resolved mission once (:meth:`Mission.write`, ``DIR/mission.toml``) and every
child reads that file.

A scenario or mission file is TOML::

    [scenario]            # ScenarioConfig fields
    grid = [80, 80]
    n_targets = 10

    [search]              # SearchConfig overrides
    horizon = 6

    [agent]               # AreaAgentConfig fields only
    acceptance_radius_m = 40.0

    [intel]               # optional: the prior report (protocol.intel)
    report_xy_m = [[1200.0, 5300.5]]
    sigma_m = 2000.0
    age_s = 1800.0

    [area]                # optional: the search area, a GeoJSON FeatureCollection
    type = "FeatureCollection"
    ...

Bundled scenarios live in ``protocol/scenarios/*.toml`` (``paper``: the paper's §5 set-up
and the bench defaults; ``small``: a seconds-long world for tests; ``copter``) and are read
with :mod:`importlib.resources`.

UAV entry (the paper: "enter the bottom edge of the search area"): the area is split
into ``n_uavs`` equal vertical strips of columns, ``[floor(i nx / n), floor((i+1) nx / n))``
for UAV ``i``; UAV ``i`` enters at the bottom edge (``iy = 0``) in the middle column of its
strip, heading north (see :func:`entry_cells`). The same strips are the lawnmower's.

Geodetic anchor: ``origin_lat_deg``, ``origin_lon_deg``, ``origin_alt_m`` place the south-west
corner of cell ``(0, 0)`` (:meth:`ScenarioConfig.area_frame`): the world, the vehicles'
homes and the agents all take it from the mission.
"""

from __future__ import annotations

import importlib.resources
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w
from numpy.typing import NDArray

from protocol.area import SearchArea, from_geojson, load_geojson
from protocol.config import ConfigError, doc, load, read_toml, to_dict
from protocol.errors import ScenarioError
from protocol.geodesy import AreaFrame
from protocol.intel import IntelReport, read_intel_file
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


def _read_source(name_or_path: str | Path) -> tuple[dict[str, Any], str]:
    """The tables of a bundled scenario name or a TOML file, and where they came from."""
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


#: the name of a run directory's mission file (``swarm sitl`` writes it, every child reads it)
MISSION_FILE = "mission.toml"

#: the tables a scenario (or mission) file may hold
TABLES = ("scenario", "search", "agent", "intel", "area")


@dataclass(frozen=True)
class AreaAgentConfig:
    """The agent settings that belong to the area's cells and airframes, which every process
    of a mission shares: where a cell counts as reached (the agent decides, the world senses
    and a simulated vehicle holds there) and the swarm's vertical give-way rule (every agent
    must apply the same for the higher id to be the one that climbs).

    A scenario file's ``[agent]`` table holds these fields only; ``--agent-set`` sets them on
    every command that has the flag."""

    acceptance_radius_m: float = field(
        default=150.0,
        metadata=doc("a cell is reached when the vehicle is this close to its centre "
                     "(horizontal): the agent decides there and the world's detector stand-in "
                     "senses; below half a cell", "m", lo=1.0),
    )
    avoid_offset_m: float = field(
        default=120.0,
        metadata=doc("vertical offset of the give-way rule: the higher UAV id climbs this "
                     "much while its planned legs pass near a peer's (avoid_near_m) or a "
                     "peer's reported path comes within the search's min_separation_m + "
                     "separation_margin_m; 0 turns the rule off (size it to the airframe's "
                     "climb rate: the climb should take well under a step)", "m",
                     lo=0.0, hi=1000.0),
    )
    avoid_near_m: float = field(
        default=1200.0,
        metadata=doc("fly the next leg avoid_offset_m higher when this UAV's next two planned "
                     "legs pass this close to a lower-id peer's planned legs (one step "
                     "before, at or after): the climb is done before the legs meet", "m",
                     lo=0.0),
    )


#: the AgentConfig-style keys that belong to the mission (:class:`AreaAgentConfig`)
AREA_AGENT_FIELDS = frozenset(f.name for f in fields(AreaAgentConfig))


def split_agent_set(over: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``--agent-set`` overrides split into the mission's (:class:`AreaAgentConfig`) and the
    agent process's own."""
    area = {k: v for k, v in over.items() if k in AREA_AGENT_FIELDS}
    rest = {k: v for k, v in over.items() if k not in AREA_AGENT_FIELDS}
    return area, rest


@dataclass(frozen=True)
class Mission:
    """One mission, resolved and validated: what every process of a swarm must agree on.

    ``scenario`` (area, cells, targets, sensor, UAVs, steps), ``search`` (the method's
    coefficients), ``agent`` (the agent settings that belong to the area), ``intel`` (the
    prior report, None: the uniform background) and ``area`` (the search area of
    ``scenario.area_geojson``, None: the whole grid). Built only by :func:`resolve_mission`;
    :meth:`to_toml` writes it as a mission file that :func:`resolve_mission` reads back to
    an equal object.
    """

    source: str
    scenario: ScenarioConfig
    search: SearchConfig
    agent: AreaAgentConfig
    intel: IntelReport | None = None
    area: SearchArea | None = None

    def with_intel(self, intel: IntelReport) -> Mission:
        """This mission with ``intel`` as its prior report (its origin must be the
        scenario's)."""
        intel.check_origin(self.scenario.origin)
        return replace(self, intel=intel)

    def tables(self) -> dict[str, Any]:
        """The mission as plain TOML tables: ``[scenario]``, ``[search]``, ``[agent]``, and
        ``[intel]`` and ``[area]`` (the search area as a GeoJSON FeatureCollection) when it
        has them. The area is written inline (``area_geojson`` empty), so the file is the
        whole mission, wherever it is copied."""
        scenario = to_dict(self.scenario)
        scenario["area_geojson"] = ""
        out: dict[str, Any] = {"scenario": scenario, "search": to_dict(self.search),
                               "agent": to_dict(self.agent)}
        if self.intel is not None:
            out["intel"] = self.intel.to_dict()
        if self.area is not None:
            out["area"] = self.area.to_geojson()
        return out

    def to_toml(self) -> str:
        """The mission file's text (the resolved values, every field written)."""
        head = (f"# the resolved mission (from {self.source}): every process of the run reads "
                "this file\n")
        return head + tomli_w.dumps(self.tables())

    def write(self, path: str | Path) -> Path:
        """Write :meth:`to_toml` to ``path``; returns it."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(p.name + ".tmp")
        tmp.write_text(self.to_toml(), encoding="utf-8")
        tmp.replace(p)
        return p


def resolve_mission(
    source: str | Path = "paper",
    *,
    scenario_set: Mapping[str, Any] | None = None,
    search_set: Mapping[str, Any] | None = None,
    agent_set: Mapping[str, Any] | None = None,
    area_file: str | Path | None = None,
    intel_file: str | Path | None = None,
    intel: IntelReport | None = None,
) -> Mission:
    """The one way a command turns its flags into a :class:`Mission`.

    ``source``: a bundled scenario name (``paper``, ``small``, ``copter``) or a scenario or
    mission TOML file. Overrides, later wins: the file's ``[scenario]`` table, then
    ``scenario_set`` (``--scenario-set``); ``area_file`` (``--area FILE.geojson``) replaces
    ``area_geojson``. The search area is that file's, else the file's ``[area]`` table (a
    mission file's inline GeoJSON), else none (the whole grid). The search config is the
    scenario's sensor, the file's ``[search]``, then ``search_set``. ``agent_set`` may hold
    any ``--agent-set`` keys: those of :class:`AreaAgentConfig` override the file's
    ``[agent]``, the rest are the agent process's (:func:`split_agent_set`). The intel
    report is ``intel``, else ``intel_file`` (``--intel``), else the file's ``[intel]``
    table, else none; its origin must be the scenario's.

    Raises :class:`ScenarioError` for a missing file or name, :class:`ConfigError` naming
    the field for anything invalid.
    """
    data, where = _read_source(source)
    unknown = sorted(set(data) - set(TABLES))
    if unknown:
        raise ConfigError(f"{where}: unknown table(s) {unknown}; known: {list(TABLES)}")
    sc_over = dict(scenario_set or {})
    if area_file is not None:
        sc_over["area_geojson"] = str(area_file)
    scenario = load(ScenarioConfig, dict(data.get("scenario", {})), sc_over)
    area = scenario.search_area()
    if area is None and "area" in data:
        try:
            area = from_geojson(data["area"])
        except ConfigError as exc:
            raise ConfigError(f"{where} [area]: {exc}") from None
        why = area.check(scenario.area_frame())
        if why:
            raise ConfigError(f"{where} [area]: search area refused: {why}")
    search = resolve_search(scenario, dict(data.get("search", {})), search_set)
    agent_tab = dict(data.get("agent", {}))
    bad = sorted(set(agent_tab) - AREA_AGENT_FIELDS)
    if bad:
        raise ConfigError(f"{where}: [agent] {bad}: a scenario's [agent] table holds only the "
                          f"settings that belong to the area {sorted(AREA_AGENT_FIELDS)}; set "
                          "the others with --agent-set or the agent's --config")
    area_over, _ = split_agent_set(agent_set or {})
    agent = load(AreaAgentConfig, agent_tab, area_over)
    if not agent.acceptance_radius_m < scenario.cell_m / 2.0:
        raise ConfigError(f"acceptance_radius_m: {agent.acceptance_radius_m} m must be below "
                          f"half a cell ({scenario.cell_m / 2.0:g} m)")
    if intel is None and intel_file is not None:
        intel = read_intel_file(intel_file)
    if intel is None and "intel" in data:
        intel = IntelReport.from_dict(data["intel"], where=f"{where} [intel]")
    if intel is not None:
        intel.check_origin(scenario.origin)
    return Mission(where, scenario, search, agent, intel, area)


def load_scenario(
    name_or_path: str | Path = "paper", overrides: Mapping[str, Any] | None = None
) -> ScenarioConfig:
    """Just the :class:`ScenarioConfig` of a bundled scenario name or a TOML file (for
    tests and tools that need only the area)."""
    return resolve_mission(name_or_path, scenario_set=overrides).scenario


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
