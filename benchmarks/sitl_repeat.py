"""Run the small SITL end-to-end scenario N times in a row; print pass count and timings.

Each repetition is one clean ``swarm sitl`` launch (3 vehicles + 3 agents + world) on the
``small`` scenario with the e2e test's settings, judged by the same criteria as
``tests/sitl_sim/test_sitl_e2e.py::test_clean_run_searches_agrees_and_matches_fastsim``.

    python benchmarks/sitl_repeat.py --runs 20 [--steps 100] [--speedup 100] [--seed 6]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from protocol.mission import resolve_mission
from sitl_sim import fastsim
from sitl_sim.launch.config import SitlConfig
from sitl_sim.launch.ports import free_port_block
from sitl_sim.launch.report import leg_times_s
from sitl_sim.launch.run import SitlRun  # noqa: E402


def noise_draws(steps: int, seed: int, n: int = 6) -> np.ndarray:
    """Targets found by the fast simulation on ``n`` sensor-noise streams of ``seed`` (the
    e2e test's reference: one draw is a poor one, docs/results: issue 13)."""
    mission = resolve_mission("small", scenario_set={"n_uavs": 3, "steps": steps})
    sc, search = mission.scenario, mission.search
    return np.array([int(fastsim.run("dmpc", sc, search, seed, sensor_stream=j)
                         .targets_found[-1]) for j in range(n)])


def judge(rep: dict, steps: int, world: dict | None = None,
          draws: np.ndarray | None = None) -> list[str]:
    """The e2e test's criteria; the list of failures (empty = pass). ``draws``: the fast
    simulation's targets over sensor-noise streams (None: the report's one draw, +-3)."""
    bad = []
    if world is not None:  # paced legs: mean leg (between readings) within 10 % of a step
        step_s = world["step_s"]
        for u in world["trajectories"]:
            legs = leg_times_s(world, int(u))
            mean = float(legs.mean()) if len(legs) else float("nan")
            if not (len(legs) > steps // 2 and 0.9 * step_s <= mean <= 1.1 * step_s):
                bad.append(f"uav {u}: {len(legs)} legs of {mean:.1f} s mean")
    for a in rep.get("agents", []):
        if not a.get("speed_commands") or a.get("speed_refused"):
            bad.append(f"uav {a.get('uav')}: speed commands {a.get('speed_commands')}, "
                       f"refused {a.get('speed_refused')}")
    fast = rep.get("fastsim_dmpc") or {}
    if rep.get("ended_by") != "agents finished":
        bad.append(f"ended_by {rep.get('ended_by')}")
    if rep.get("crashes"):
        bad.append(f"crashes {[c['name'] for c in rep['crashes']]}")
    if any(a.get("decisions") != steps for a in rep.get("agents", [])):
        bad.append("decisions " + str([a.get("decisions") for a in rep.get("agents", [])]))
    if not (rep.get("targets_found") or 0) >= 1:
        bad.append("no target found")
    div = rep.get("max_cim_divergence")
    if div is None or div >= 1e-6:
        bad.append(f"max_cim_divergence {div}")
    if any(a.get("late_observations") for a in rep.get("agents", [])):
        bad.append("late observations " + str([a.get("late_observations")
                                               for a in rep.get("agents", [])]))
    cov, fc = rep.get("coverage"), fast.get("coverage")
    if cov is None or fc is None or abs(cov - fc) > 0.20 * fc:
        bad.append(f"coverage {cov} vs fastsim {fc}")
    tf, ft = rep.get("targets_found"), fast.get("targets_found")
    if draws is not None:
        tol = max(3.0 * float(draws.std()), 2.0)
        if tf is None or abs(tf - float(draws.mean())) > tol:
            bad.append(f"targets {tf} vs fastsim noise draws {draws.tolist()}")
    elif tf is None or ft is None or abs(tf - ft) > 3:
        bad.append(f"targets {tf} vs fastsim {ft}")
    return bad


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--speedup", type=float, default=100.0)
    ap.add_argument("--seed", type=int, default=6)
    ap.add_argument("--out", default="", help="keep each run's output under this directory")
    a = ap.parse_args()
    root = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="sitl-repeat-"))
    passed, rows = 0, []
    draws = noise_draws(a.steps, a.seed)
    print(f"fast simulation, 6 sensor-noise draws: targets {draws.tolist()}", flush=True)
    for k in range(a.runs):
        base, zport = free_port_block(3)
        cfg = SitlConfig(uavs=3, scenario="small", speedup=a.speedup, steps=a.steps,
                         seed=a.seed, out_dir=str(root / f"run{k:02d}"), base_port=base,
                         zenoh_port=zport, gcs_udp="", max_wall_s=180.0)
        t0 = time.monotonic()
        try:
            with SitlRun(cfg) as run:
                run.start()
                run.supervise()
                rep = run.finish()
            wpath = Path(cfg.out_dir) / "world.json"
            world = json.loads(wpath.read_text()) if wpath.exists() else None
            bad = judge(rep, a.steps, world, draws)
        except Exception as exc:  # noqa: BLE001 - a failed launch is a failed run
            rep, bad = {}, [f"{type(exc).__name__}: {exc}"]
        wall = time.monotonic() - t0
        ok = not bad
        passed += ok
        d2s = rep.get("decision_to_setpoint_ms") or {}
        rows.append({"run": k, "ok": ok, "wall_s": round(wall, 1), "bad": bad,
                     "coverage": rep.get("coverage"), "targets": rep.get("targets_found"),
                     "div": rep.get("max_cim_divergence"), "d2s_p99": d2s.get("p99")})
        print(f"run {k:2d}: {'PASS' if ok else 'FAIL'} wall {wall:5.1f} s coverage "
              f"{rep.get('coverage')} targets {rep.get('targets_found')} div "
              f"{rep.get('max_cim_divergence')} d2s p99 {d2s.get('p99')} {bad or ''}",
              flush=True)
    walls = [r["wall_s"] for r in rows]
    print(f"passed {passed}/{a.runs}; wall per run min {min(walls):.1f} s, "
          f"median {sorted(walls)[len(walls) // 2]:.1f} s, max {max(walls):.1f} s")
    p99s = [r["d2s_p99"] for r in rows if r["d2s_p99"] is not None]
    divs = [r["div"] for r in rows if r["div"] is not None]
    if p99s:
        print(f"decision_to_setpoint p99 per run: median {sorted(p99s)[len(p99s) // 2]:.1f} ms,"
              f" max {max(p99s):.1f} ms; max CIM divergence {max(divs, default=None)}")
    (root / "sitl_repeat.json").write_text(json.dumps(rows, indent=1) + "\n")
    print(f"details: {root / 'sitl_repeat.json'}")
    return 0 if passed == a.runs else 1


if __name__ == "__main__":
    raise SystemExit(main())
