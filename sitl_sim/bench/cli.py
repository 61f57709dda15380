"""``swarm bench``: the paper's comparison of dmpc, dmpc-nopred, lawnmower and greedy."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from autonomy.core.baselines import METHODS
from protocol.config import ConfigError, add_set_argument, set_overrides
from protocol.mission import resolve_mission
from sitl_sim.bench.runner import BENCH_METHODS, Stopwatch, Task, run_tasks
from sitl_sim.bench.store import RunStore
from sitl_sim.bench.summary import summarize, write_outputs
from sitl_sim.bench.sweep import summarize_sweep, sweep_tasks, sweep_weightings, write_sweep
from sitl_sim.core_cache import build_core_cache
from sitl_sim.errors import SimError
from sitl_sim.hostload import calibration_ms, cpu_share, read_cpu_times

HELP = (
    "Run the §5 comparison in the fast simulation (defaults: the paper's scenario, "
    "80x80 cells of 1 km, 10 targets, 3 UAVs, 1000 steps, 20 seeds, all four methods) "
    "and write DIR/summary.json, DIR/curves.csv and PNG plots."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="paper",
                        help="bundled scenario name (paper, small) or a TOML file [paper]")
    parser.add_argument("--seeds", type=int, default=20, help="number of seeds 0..N-1 [20]")
    parser.add_argument("--seed0", type=int, default=0, help="first seed [0]")
    parser.add_argument("--steps", type=int, help="decision steps per run [scenario: 1000]")
    parser.add_argument("--methods", default=",".join(METHODS),
                        help=f"comma-separated subset of {','.join(BENCH_METHODS)} [all but "
                        "oracle, the ceiling: no flight constraints, exact belief]")
    parser.add_argument("--uavs", type=int, help="number of UAVs [scenario: 3]")
    parser.add_argument("--grid", help="grid NXxNY or N [scenario: 80x80]")
    parser.add_argument("--targets", type=int, help="number of targets [scenario: 10]")
    parser.add_argument("--area", metavar="FILE.geojson", default=None,
                        help="search area inside the grid (polygons, holes, no-fly zones): "
                        "every method keeps to it, coverage is of its cells [the "
                        "scenario's area_geojson, else the whole grid]")
    parser.add_argument("--horizon", type=int, help="DMPC horizon N [SearchConfig default]")
    parser.add_argument("--out", default="bench-out", help="output directory [bench-out]")
    add_set_argument(parser, "search")
    add_set_argument(parser, "scenario")
    parser.add_argument("--workers", type=int, default=2,
                        help="worker processes over (method, seed) runs; 1 = in-process [2]")
    parser.add_argument("--sweep-lambda", action="store_true",
                        help="also run dmpc over a grid of lambda weightings; write "
                             "sweep.json/csv and sweep.png (targets found vs coverage)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--fresh", action="store_true",
                        help="run every (method, seed) again, ignoring the runs kept in "
                             "OUT/runs from an earlier, interrupted or finished, bench")


def _grid(text: str) -> list[int]:
    parts = text.lower().replace(",", "x").split("x")
    try:
        vals = [int(p) for p in parts if p.strip()]
    except ValueError:
        raise ConfigError(f"grid: {text!r} is not NXxNY or N") from None
    if len(vals) == 1:
        vals = vals * 2
    if len(vals) != 2:
        raise ConfigError(f"grid: {text!r} is not NXxNY or N")
    return vals


def _table(summary: dict[str, Any]) -> str:
    rows = [("method", "found mean", "std", "coverage", "std", "p50 ms", "p99 ms", "claims",
             "precision", "recall", "confirmed")]

    def frac(v: float | None) -> str:
        return "n/a" if v is None else f"{v:.2f}"

    for name, s in summary["methods"].items():
        cl = s.get("claims") or {}
        rows.append(
            (
                name,
                f"{s['targets_found']['mean']:.2f}",
                f"{s['targets_found']['std']:.2f}",
                f"{s['coverage']['mean']:.3f}",
                f"{s['coverage']['std']:.3f}",
                f"{s['decision_ms']['p50']:.2f}",
                f"{s['decision_ms']['p99']:.2f}",
                f"{cl.get('n_claims_mean', float('nan')):.1f}",
                frac(cl.get("precision_mean")),
                frac(cl.get("recall_mean")),
                f"{cl.get('confirmed_real_mean', float('nan')):.2f}",
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in
                       enumerate(zip(r, widths, strict=True))) for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    for name, v in summary.get("dmpc_vs", {}).items():
        line = (f"dmpc vs {name}: margin {v['margin']:+.2f} targets, unpaired s.e. "
                f"{v['se']:.2f} -> {'beats' if v['beats'] else 'does NOT beat'}")
        if v.get("se_paired") is not None:
            line += (f"; paired s.e. {v['se_paired']:.2f} -> "
                     f"{'beats' if v['beats_paired'] else 'does NOT beat'}, "
                     f"{'firm' if v['firm'] else 'NOT firm'} at 2 s.e. "
                     f"(seeds won/tied/lost {v['wins']}/{v['ties']}/{v['losses']})")
        lines.append(line)
    n = _n_seeds(summary)
    ses = [v["se_paired"] for v in summary.get("dmpc_vs", {}).values()
           if v.get("se_paired") is not None]
    if ses and n:
        se = float(np.median(ses))
        line = (f"how firm: on {n} seeds a paired s.e. is about {se:.2f} targets, so only a "
                f"margin above {2 * se:.2f} is firm (2 s.e.)")
        if n < 100:
            line += f"; 100 seeds would bring that to about {2 * se * math.sqrt(n / 100):.2f}"
        lines.append(line)
    for name, frac_ in (summary.get("fraction_of_oracle") or {}).items():
        if frac_ is not None:
            lines.append(f"{name}: {100 * frac_:.0f} % of the ceiling's (oracle) mean targets")
    if summary.get("area_cells") is not None:
        outside = {k: v.get("looks_outside_area", 0) for k, v in summary["methods"].items()}
        lines.append(f"search area: {summary['area_cells']} cells; coverage is of them; looks "
                     "outside it: " + ", ".join(f"{k} {v}" for k, v in outside.items()))
    if summary.get("coverage_limit") is not None:
        lines.append(f"coverage limit of this footprint (every look on a new cell): "
                     f"{summary['coverage_limit']:.3f}")
    t = summary.get("timing") or {}
    host = t.get("host_cpu") or {}
    cal = t.get("calibration_ms") or [None, None]
    lines.append(f"wall {summary['wall_s']:.1f} s on {summary['workers']} worker(s), CPU "
                 f"{t.get('cpu_s', float('nan')):.1f} s, host steal "
                 f"{host.get('steal_pct', 'n/a')} %, calibration {cal[0]} / {cal[1]} ms "
                 f"(before / after; runs made {t.get('runs_made')}, resumed "
                 f"{t.get('runs_resumed')})")
    return "\n".join(lines)


def _n_seeds(summary: dict[str, Any]) -> int:
    methods: dict[str, dict[str, Any]] = summary["methods"]
    d = methods.get("dmpc") or next(iter(methods.values()), {})
    return int(d.get("n_runs", 0))


def run(args: argparse.Namespace) -> int:
    try:
        sc_over: dict[str, Any] = set_overrides(args, "scenario")
        if args.steps is not None:
            sc_over["steps"] = args.steps
        if args.uavs is not None:
            sc_over["n_uavs"] = args.uavs
        if args.targets is not None:
            sc_over["n_targets"] = args.targets
        if args.grid is not None:
            sc_over["grid"] = _grid(args.grid)
        se_over = set_overrides(args, "search")
        if args.horizon is not None:
            se_over["horizon"] = args.horizon
        mission = resolve_mission(args.scenario, scenario_set=sc_over, search_set=se_over,
                                  area_file=args.area)
        scenario, search = mission.scenario, mission.search
        area = (None if mission.area is None
                else mission.area.cell_mask(scenario.area_frame()))
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
        if args.seeds < 1:
            raise ConfigError(f"seeds: {args.seeds} must be >= 1")
        if args.workers < 1:
            raise ConfigError(f"workers: {args.workers} must be >= 1")
        seeds = list(range(args.seed0, args.seed0 + args.seeds))
        tasks = [Task(m, s, scenario, search, area=area) for m in methods for s in seeds]
        bad = [m for m in methods if m not in BENCH_METHODS]
        if bad:
            raise ConfigError(f"methods: unknown {bad}; known: {list(BENCH_METHODS)}")
        weightings = sweep_weightings(search) if args.sweep_lambda else []
        tasks += sweep_tasks(scenario, search, weightings, seeds, area)
    except (ConfigError, SimError) as exc:
        print(f"swarm bench: {exc}", file=sys.stderr)
        return 2

    # every finished run is kept in OUT/runs: the same command again resumes where it stopped
    store = RunStore(Path(args.out) / "runs")
    if args.fresh:
        store.clear()
    stored = [store.load(t) for t in tasks]
    todo = [t for t, r in zip(tasks, stored, strict=True) if r is None]
    if len(todo) < len(tasks):
        print(f"swarm bench: resuming: {len(tasks) - len(todo)} of {len(tasks)} runs are in "
              f"{store.directory} (--fresh to run them again)", file=sys.stderr)
    cal0, cpu0, host0 = calibration_ms(), os.times(), read_cpu_times()
    watch = Stopwatch()
    if todo:
        # the compiled loops (search core, truth) into their disk cache once, before the workers
        # (each would otherwise compile them after an install or an update: ~14 CPU s here)
        took_s = build_core_cache()
        if took_s is not None:
            print(f"swarm bench: compiled the search's loops in {took_s:.1f} s (after "
                  "an install or an update; then cached)", file=sys.stderr)
    bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), unit="run",
               disable=args.no_progress, file=sys.stderr)

    def on_result(key: str, r: Any) -> None:
        bar.set_postfix_str(f"{key} seed {r.seed}: {int(r.targets_found[-1])} found")
        bar.update(1)

    try:
        results = run_tasks(todo, workers=args.workers, on_result=on_result,
                            on_task=store.save)
    finally:
        bar.close()
    wall_s = watch.elapsed_s()
    cpu1, host1 = os.times(), read_cpu_times()
    for t, r in zip(tasks, stored, strict=True):
        if r is not None:
            results.setdefault(t.key, []).append(r)
    for rs in results.values():
        rs.sort(key=lambda x: x.seed)
    timing = {
        "wall_s": round(wall_s, 3),
        # this process and its workers, user + system (the workers are reaped by now)
        "cpu_s": round(sum(cpu1[:4]) - sum(cpu0[:4]), 3),
        "host_cpu": cpu_share(host0, host1),
        "calibration_ms": [cal0, calibration_ms()],
        "runs_made": len(todo),
        "runs_resumed": len(tasks) - len(todo),
    }
    main = {m: results[m] for m in methods}
    summary = summarize(
        main, scenario=scenario, search=search, wall_s=wall_s, workers=args.workers,
        area_cells=None if area is None else int(area.sum()))
    summary["seeds"] = seeds
    summary["timing"] = timing
    if weightings:
        # the pool also ran the sweep: wall_s is not the plain comparison's
        summary["wall_includes_sweep_runs"] = len(tasks) - len(methods) * len(seeds)
    summary["scenario_source"] = str(args.scenario)
    paths = write_outputs(args.out, main, summary, scenario)
    if weightings:
        sweep = summarize_sweep(results, weightings, summary["methods"])
        paths += write_sweep(args.out, sweep)
    print(_table(summary))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0
