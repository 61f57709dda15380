"""Every bundled scenario takes 12, 24 (and as many UAVs as its edge has cells): entry
cells, strips, homes, altitudes, ports and the children's command lines."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from protocol.config import ConfigError
from protocol.mission import entry_cells, strips
from sitl_sim.launch.config import SitlConfig
from sitl_sim.launch.run import SitlRun
from sitl_sim.launch.specs import alt_m

SCENARIOS = {"paper": "plane", "small": "plane", "plane": "plane", "copter": "copter"}


@pytest.mark.parametrize(("scenario", "n"), list(itertools.product(SCENARIOS, (12, 24))))
def test_a_bundled_scenario_takes_n_uavs(scenario: str, n: int, tmp_path: Path) -> None:
    cfg = SitlConfig(scenario=scenario, uavs=n, frame=SCENARIOS[scenario],
                     out_dir=str(tmp_path), speedup_mode="auto")
    run = SitlRun(cfg)
    sc = run.scenario
    assert run.n == n and sc.n_uavs == n
    nx, ny = sc.shape
    cells = entry_cells(sc)
    assert cells.shape == (n, 2) and len({tuple(c) for c in cells.tolist()}) == n
    assert np.all(cells[:, 1] == 0) and np.all((cells[:, 0] >= 0) & (cells[:, 0] < nx))
    st = strips(nx, n)  # each UAV's own strip of columns, covering the grid once
    assert st[0][0] == 0 and st[-1][1] == nx and all(b > a for a, b in st)
    assert all(a1 == b0 for (_, a1), (b0, _) in itertools.pairwise(st))
    assert all(a <= c < b for (a, b), c in zip(st, cells[:, 0], strict=True))
    # homes at the entry cells, the closest two at least a cell apart on the ground
    frame = sc.area_frame()
    ne = [frame.latlon_to_ned(lat, lon, alt)[:2] for lat, lon, alt, _ in run.specs.homes]
    closest = min(math.dist(a, b) for a, b in itertools.combinations(ne, 2))
    assert closest >= 0.99 * sc.cell_m
    assert len({alt_m(cfg, i) for i in range(n)}) == n  # an altitude block each
    ports = run.port_map()
    assert len(set(ports.values())) == len(ports) == 1 + 2 * n
    argv = [run.specs.vehicle(i).argv for i in range(n)] + [run.specs.agent(i).argv
                                                              for i in range(n)]
    assert len({tuple(a) for a in argv}) == 2 * n
    w = run.specs.world().argv
    assert "--speedup-file" in w and w[w.index("--start-speedup") + 1] == "1.0"


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_more_uavs_than_edge_cells_is_refused_naming_the_field(scenario: str,
                                                               tmp_path: Path) -> None:
    edge = SitlRun(SitlConfig(scenario=scenario, out_dir=str(tmp_path))).scenario.shape[0]
    SitlRun(SitlConfig(scenario=scenario, uavs=min(edge, 64), out_dir=str(tmp_path)))
    if edge < 64:
        with pytest.raises(ConfigError, match="n_uavs"):
            SitlRun(SitlConfig(scenario=scenario, uavs=edge + 1, out_dir=str(tmp_path)))
