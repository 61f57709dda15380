"""The mission definition every process loads: bundled scenarios, bad files, overrides, the
mission file's round trip, the step."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from protocol.area import SearchArea, Zone
from protocol.errors import ConfigError, ScenarioError
from protocol.intel import IntelReport
from protocol.mission import (
    AreaAgentConfig,
    decision_step,
    entry_cells,
    load_scenario,
    resolve_mission,
    split_agent_set,
)
from protocol.search import SearchConfig


def test_bundled_scenarios_load() -> None:
    paper = resolve_mission("paper")
    assert paper.scenario.shape == (80, 80) and paper.scenario.step_s == 25.0
    assert paper.search == SearchConfig()  # no [search] table: the documented defaults
    assert paper.agent == AreaAgentConfig() and paper.intel is None and paper.area is None
    assert resolve_mission("copter").agent.acceptance_radius_m == 21.0
    small = load_scenario("small", {"n_uavs": 2})
    assert small.shape == (40, 40) and small.n_uavs == 2
    assert entry_cells(small).tolist() == [[9, 0], [29, 0]]


def test_unknown_name_and_missing_file_are_scenario_errors(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="bundled: \\['copter', 'paper', 'plane', 'small'\\]"):
        load_scenario("no-such-scenario")
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "missing.toml")
    assert issubclass(ScenarioError, ConfigError)  # the CLIs report it as a bad configuration


@pytest.mark.parametrize("text, match", [
    ("[scenario]\ngrid = [80, 80]\nn_targets = -1\n", "n_targets"),
    ("[scenario]\nbogus = 1\n", "unknown field"),
    ("[sceanrio]\n", "unknown table"),
    ("[scenario\n", "bad.toml"),
])
def test_bad_scenario_files_name_what_is_wrong(tmp_path: Path, text: str, match: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_scenario(f)


def test_decision_step_is_exact_at_boundaries() -> None:
    step_s = 1000.0 / 30.0  # not a binary fraction
    for k in (0, 1, 7, 999, 10**6):
        assert decision_step(k * step_s, step_s) == k
    assert decision_step(3 * step_s - 1e-3, step_s) == 2
    assert decision_step(-1.0, step_s) == -1


def test_overrides_name_the_field_and_later_wins() -> None:
    m = resolve_mission("copter", scenario_set={"n_uavs": "2"}, search_set={"horizon": "4"},
                        agent_set={"acceptance_radius_m": "20", "window_steps": "3"})
    assert m.scenario.n_uavs == 2 and m.search.horizon == 4
    assert m.agent.acceptance_radius_m == 20.0  # the flag wins over the file's [agent]
    assert m.search.p_d == m.scenario.p_d  # the scenario's sensor is the search's belief
    for kw, name in [({"scenario_set": {"bogus": 1}}, "bogus"),
                     ({"search_set": {"bogus_too": 1}}, "bogus_too"),
                     ({"scenario_set": {"n_uavs": "0"}}, "n_uavs"),
                     ({"agent_set": {"acceptance_radius_m": "120"}}, "acceptance_radius_m")]:
        with pytest.raises(ConfigError, match=name):
            resolve_mission("copter", **kw)  # 120 m: more than half a 200 m cell


def test_split_agent_set_keeps_the_missions_fields_apart() -> None:
    assert split_agent_set({"acceptance_radius_m": 3, "alt_m": 5}) == (
        {"acceptance_radius_m": 3}, {"alt_m": 5})


def test_a_scenarios_agent_table_holds_only_the_missions_fields(tmp_path: Path) -> None:
    src = (Path(__file__).parents[2] / "protocol" / "scenarios" / "small.toml").read_text()
    (tmp_path / "bad.toml").write_text(src + "\n[agent]\nacceptance_radius_m = -5.0\n")
    with pytest.raises(ConfigError, match="acceptance_radius_m"):
        resolve_mission(tmp_path / "bad.toml")
    (tmp_path / "own.toml").write_text(src + "\n[agent]\nalt_m = 100.0\n")
    with pytest.raises(ConfigError, match=r"\['alt_m'\].*--agent-set"):
        resolve_mission(tmp_path / "own.toml")


def _west_half() -> SearchArea:
    """The western 20 of the small scenario's 40 columns (1 km cells)."""
    frame = load_scenario("small").area_frame()
    pts = [frame.ned_to_latlon(n_m, e_m, 0.0)[:2]
           for n_m, e_m in ((100.0, 100.0), (100.0, 19900.0), (39900.0, 19900.0),
                            (39900.0, 100.0))]
    return SearchArea((Zone(True, tuple((float(a), float(b)) for a, b in pts)),))


def test_the_mission_file_is_the_whole_mission(tmp_path: Path) -> None:
    area = _west_half()
    (tmp_path / "west.geojson").write_text(json.dumps(area.to_geojson()))
    sc = load_scenario("small")
    intel = IntelReport.of([[1000.1234, 2000.0], [3000.0, 4000.5]], 2000.0, 1800.0,
                           origin=sc.origin, seed=7)
    m = resolve_mission("small", scenario_set={"steps": 50}, search_set={"horizon": 3},
                        agent_set={"acceptance_radius_m": 140},
                        area_file=tmp_path / "west.geojson").with_intel(intel)
    path = m.write(tmp_path / "run" / "mission.toml")
    (tmp_path / "west.geojson").unlink()  # the area travels inside the mission file
    back = resolve_mission(path)
    assert back.scenario == dataclasses.replace(m.scenario, area_geojson="")
    assert (back.search, back.agent, back.intel, back.area) == (m.search, m.agent, m.intel,
                                                                m.area)
    assert back.intel is not None and back.intel.report_xy_m[0, 0] == 1000.123  # mm
    assert back.area is not None
    frame = sc.area_frame()
    assert back.area.cell_mask(frame).sum() == 20 * 40
    # a flag given with a mission file still wins
    assert resolve_mission(path, scenario_set={"steps": 9}).scenario.steps == 9


def test_an_intel_report_for_another_origin_is_refused(tmp_path: Path) -> None:
    intel = IntelReport.of([[0.0, 0.0]], 1.0, 1.0, origin=(0.0, 0.0, 0.0))
    intel.write_json(tmp_path / "intel.json")
    with pytest.raises(ConfigError, match="origin"):
        resolve_mission("small", intel_file=tmp_path / "intel.json")
    with pytest.raises(ConfigError, match="origin"):
        resolve_mission("small").with_intel(intel)
