"""The run's plots: the bench's figures drawn from ``world.json`` and the agents' maps.

Targets found and coverage against the step (with the fast simulation's dmpc curve for the
same seed), and the trajectories over the final map (the agent with the latest checkpoint).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from protocol.jsonfile import read_json
from protocol.mission import ScenarioConfig
from protocol.search import SearchConfig
from sitl_sim import fastsim, plots
from sitl_sim.errors import SitlError
from sitl_sim.launch.report import load_checkpoints


@dataclass(frozen=True)
class _PlotRun:
    """Duck-typed stand-in for :class:`sitl_sim.fastsim.RunResult` for the bench plots."""

    method: str
    seed: int
    trajectories: np.ndarray  # (n_uavs, T, 2) cells (float)
    target_tracks_m: np.ndarray  # (T, n_targets, 2)
    report_xy_m: np.ndarray
    found_step: np.ndarray
    final_p: np.ndarray
    coverage: np.ndarray


def _world_curves(world: Mapping[str, Any]) -> dict[str, np.ndarray]:
    c = world.get("curves") or {}
    return {"targets_found": np.asarray(c.get("targets_found", []), dtype=np.float64),
            "coverage": np.asarray(c.get("coverage", []), dtype=np.float64)}


def write_plots(
    out_dir: str | Path,
    scenario: Any,
    seed: int,
    fast: Any = None,
) -> list[Path]:
    """The bench's plots for this run: targets found and coverage vs step (with the fast
    simulation's dmpc curve for the same seed when given) and the trajectories over the
    final map. Needs ``world.json``; the map is the agent with the latest checkpoint's."""
    out = Path(out_dir)
    world = read_json(out / "world.json")
    if world is None:
        return []
    wc = _world_curves(world)
    cv: dict[str, dict[str, np.ndarray]] = {}
    if wc["coverage"].size:
        z = np.zeros_like(wc["coverage"])
        cv["sitl"] = {"targets_found_mean": wc["targets_found"], "targets_found_std": z,
                      "coverage_mean": wc["coverage"], "coverage_std": z}
    if fast is not None:
        f = np.asarray(fast.targets_found, dtype=np.float64)
        cv["dmpc"] = {"targets_found_mean": f, "targets_found_std": np.zeros_like(f),
                      "coverage_mean": np.asarray(fast.coverage),
                      "coverage_std": np.zeros_like(f)}
    paths: list[Path] = []
    if cv:
        paths.append(plots.plot_targets_found(cv, out / "targets_found.png", scenario.n_targets))
        paths.append(plots.plot_coverage(cv, out / "coverage.png"))
    # final map: the agent whose last checkpoint is the latest
    best: tuple[int, np.ndarray] | None = None
    for npz in sorted(out.glob("agent*_cim.npz")):
        try:
            cps = load_checkpoints(npz)
        except (SitlError, OSError, ValueError):
            continue
        k = max(cps)
        if best is None or k > best[0]:
            best = (k, cps[k])
    final_p = best[1] if best else np.full(scenario.shape, 1e-6)
    cell = float(scenario.cell_m)
    trajs = []
    for u in range(scenario.n_uavs):
        tr = ((world.get("trajectories") or {}).get(str(u)) or {}).get("track_t_n_e_alt") or []
        a = np.asarray(tr, dtype=np.float64).reshape(-1, 4)
        trajs.append(np.stack([a[:, 2] / cell - 0.5, a[:, 1] / cell - 0.5], axis=1))
    t_max = max((len(t) for t in trajs), default=0)
    if t_max == 0:
        return paths
    traj = np.full((len(trajs), t_max, 2), np.nan)
    for u, t in enumerate(trajs):
        if len(t):
            traj[u, : len(t)] = t
            traj[u, len(t):] = t[-1]
    tt = world.get("target_tracks") or {}
    tracks = np.asarray(tt.get("xy_m", []), dtype=np.float64)
    if tracks.ndim != 3:
        tracks = np.zeros((1, 0, 2))
    run = _PlotRun(
        method="sitl", seed=int(seed), trajectories=traj, target_tracks_m=tracks,
        report_xy_m=np.asarray(world.get("report_xy_m", []), dtype=np.float64).reshape(-1, 2),
        found_step=np.asarray(world.get("found_step", []), dtype=np.int64),
        final_p=final_p, coverage=np.asarray([float(world.get("coverage") or 0.0)]),
    )
    paths.append(plots.plot_trajectories(run, scenario, out / "trajectories_sitl.png"))  # type: ignore[arg-type]
    return paths


def fastsim_reference(scenario: ScenarioConfig, search: SearchConfig,
                      seed: int) -> fastsim.RunResult:
    """``fastsim.run('dmpc', ...)`` on the same scenario, search config and seed."""
    return fastsim.run("dmpc", scenario, search, int(seed))
