"""The paper's §5 comparison: every method over many seeds of the fast simulation.

:func:`run_bench` runs each ``(method, seed)`` pair with :func:`sitl_sim.fastsim.run`,
in parallel over processes (``concurrent.futures.ProcessPoolExecutor``); runs are
independent and deterministic, so the result does not depend on ``workers``.
:func:`summarize` reduces them to the figures of issue 2, :func:`curves` to the mean
curves of Figs. 8-9, and :func:`write_outputs` writes ``summary.json``, ``curves.csv``
and the PNG plots. :func:`run_sweep` runs ``dmpc`` over a grid of lambda weightings
(targets found against coverage, one point per weighting).

The bench is the composition layer on top of the core and the simulator (like the
CLI), so it imports :mod:`sitl_sim.fastsim`; nothing in the core imports it.
Nothing here prints; progress is reported through an ``on_result`` callback.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np

from autonomy.core.baselines import METHODS
from autonomy.core.config import SearchConfig
from protocol.config import ConfigError, to_dict
from protocol.mission import ScenarioConfig
from sitl_sim.fastsim import RunResult, run

#: cost order used to schedule runs (slow first balances the pool)
_COST_ORDER = {"dmpc": 0, "dmpc-nopred": 1, "greedy": 2, "lawnmower": 3}

#: default lambda weightings of ``--sweep-lambda``, as multipliers of the configured
#: (lambda_entropy, lambda_target, lambda_coop). Only the ratios matter (the planner's
#: argmax is invariant to scaling all three), so the grid moves two ratios: the
#: cooperation weight against the information terms (0 to 8x), and the balance
#: between entropy reduction and target discovery (each alone, and 4:1 either way).
SWEEP_MULTIPLIERS: tuple[tuple[float, float, float], ...] = (
    (1.0, 1.0, 0.0),
    (1.0, 1.0, 0.25),
    (1.0, 1.0, 0.5),
    (1.0, 1.0, 1.0),
    (1.0, 1.0, 2.0),
    (1.0, 1.0, 4.0),
    (1.0, 1.0, 8.0),
    (0.0, 1.0, 1.0),
    (1.0, 0.0, 1.0),
    (4.0, 1.0, 1.0),
    (1.0, 4.0, 1.0),
)


@dataclasses.dataclass(frozen=True)
class Task:
    """One run of the bench: a method, a seed and the configuration it runs with."""

    method: str
    seed: int
    scenario: ScenarioConfig
    search: SearchConfig
    label: str = ""

    @property
    def key(self) -> str:
        return self.label or self.method


def _run_task(task: Task) -> tuple[str, RunResult]:
    return task.key, run(task.method, task.scenario, task.search, task.seed)


def run_tasks(
    tasks: Sequence[Task],
    *,
    workers: int = 2,
    on_result: Callable[[str, RunResult], None] | None = None,
) -> dict[str, list[RunResult]]:
    """Run ``tasks`` (in ``workers`` processes; 1 = in this process).

    Returns ``{task.key: [RunResult sorted by seed]}``.
    """
    if workers < 1:
        raise ConfigError(f"workers: {workers} must be >= 1")
    out: dict[str, list[RunResult]] = {}
    ordered = sorted(tasks, key=lambda t: (_COST_ORDER.get(t.method, 9), t.seed))

    def take(key: str, r: RunResult) -> None:
        out.setdefault(key, []).append(r)
        if on_result is not None:
            on_result(key, r)

    if workers == 1:
        for t in ordered:
            take(*_run_task(t))
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            pending = {pool.submit(_run_task, t) for t in ordered}
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    take(*f.result())
    for rs in out.values():
        rs.sort(key=lambda r: r.seed)
    return out


def run_bench(
    scenario: ScenarioConfig,
    search: SearchConfig,
    methods: Sequence[str] = METHODS,
    seeds: Iterable[int] = range(20),
    *,
    workers: int = 2,
    on_result: Callable[[str, RunResult], None] | None = None,
) -> dict[str, list[RunResult]]:
    """Every method in ``methods`` on every seed. Returns ``{method: [RunResult]}``."""
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise ConfigError(f"methods: unknown {bad}; known: {list(METHODS)}")
    seeds = list(seeds)
    tasks = [Task(m, s, scenario, search) for m in methods for s in seeds]
    return run_tasks(tasks, workers=workers, on_result=on_result)


def _stats(values: np.ndarray) -> dict[str, Any]:
    v = np.asarray(values, dtype=np.float64)
    n = v.size
    std = float(v.std(ddof=1)) if n > 1 else 0.0
    return {
        "mean": float(v.mean()) if n else math.nan,
        "std": std,
        "sem": std / math.sqrt(n) if n > 1 else 0.0,
        "per_seed": [float(x) for x in v],
    }


def summarize_method(results: Sequence[RunResult]) -> dict[str, Any]:
    """Figures of one method over its runs (final step; decision times over all runs)."""
    found = np.array([r.targets_found[-1] for r in results], dtype=np.float64)
    cov = np.array([r.coverage[-1] for r in results], dtype=np.float64)
    dec_ms = np.concatenate([r.decision_s for r in results]) * 1e3
    return {
        "n_runs": len(results),
        "seeds": [r.seed for r in results],
        "targets_found": _stats(found),
        "coverage": _stats(cov),
        "decision_ms": {
            "p50": float(np.percentile(dec_ms, 50)),
            "p99": float(np.percentile(dec_ms, 99)),
            "max": float(dec_ms.max()),
            "mean": float(dec_ms.mean()),
            "n": int(dec_ms.size),
        },
        "run_wall_s": _stats(np.array([r.wall_s for r in results])),
    }


def compare(summary_methods: Mapping[str, Any], ref: str = "dmpc") -> dict[str, Any]:
    """``ref`` against each other method: margin in targets found and its standard errors.

    ``se`` is the unpaired standard error of the difference of means,
    ``sqrt(sem_ref^2 + sem_other^2)``; ``beats`` = margin > se. When both methods ran on
    the same seeds (the same targets, report and target motion), ``se_paired`` is the
    standard error of the mean per-seed difference and ``beats_paired`` = margin >
    se_paired; ``wins``/``ties``/``losses`` count the seeds. Otherwise those are None.
    """
    out: dict[str, Any] = {}
    if ref not in summary_methods:
        return out
    a = summary_methods[ref]["targets_found"]
    seeds_a = summary_methods[ref].get("seeds")
    for name, s in summary_methods.items():
        if name == ref:
            continue
        b = s["targets_found"]
        margin = a["mean"] - b["mean"]
        se = math.hypot(a["sem"], b["sem"])
        row: dict[str, Any] = {"margin": margin, "se": se, "beats": bool(margin > se),
                               "se_paired": None, "beats_paired": None,
                               "wins": None, "ties": None, "losses": None}
        if seeds_a is not None and seeds_a == s.get("seeds") and len(seeds_a) > 1:
            d = np.asarray(a["per_seed"]) - np.asarray(b["per_seed"])
            se_p = float(d.std(ddof=1) / math.sqrt(d.size))
            row.update(se_paired=se_p, beats_paired=bool(margin > se_p),
                       wins=int((d > 0).sum()), ties=int((d == 0).sum()),
                       losses=int((d < 0).sum()))
        out[name] = row
    return out


def summarize(
    results: Mapping[str, Sequence[RunResult]],
    *,
    scenario: ScenarioConfig,
    search: SearchConfig,
    wall_s: float,
    workers: int,
) -> dict[str, Any]:
    """The ``summary.json`` document."""
    methods = {name: summarize_method(rs) for name, rs in results.items()}
    doc: dict[str, Any] = {
        "methods": methods,
        "dmpc_vs": compare(methods),
        "wall_s": float(wall_s),
        "workers": int(workers),
        "scenario": to_dict(scenario),
        "search": to_dict(search),
    }
    if "dmpc" in methods:
        d = methods["dmpc"]
        doc["bar"] = {
            "dmpc_beats_each_by_1_se": all(v["beats"] for v in doc["dmpc_vs"].values()),
            "dmpc_beats_each_by_1_paired_se": all(
                bool(v["beats_paired"]) for v in doc["dmpc_vs"].values()),
            "dmpc_coverage_ge_0.40": d["coverage"]["mean"] >= 0.40,
            "dmpc_p99_decision_lt_5ms": d["decision_ms"]["p99"] < 5.0,
            "wall_lt_120s": wall_s < 120.0,
        }
    return doc


def curves(results: Mapping[str, Sequence[RunResult]]) -> dict[str, dict[str, np.ndarray]]:
    """Per method, per step means/stds over seeds: ``targets_found_*`` and ``coverage_*``."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for name, rs in results.items():
        f = np.stack([r.targets_found for r in rs]).astype(np.float64)
        c = np.stack([r.coverage for r in rs])
        out[name] = {
            "targets_found_mean": f.mean(axis=0),
            "targets_found_std": f.std(axis=0),
            "coverage_mean": c.mean(axis=0),
            "coverage_std": c.std(axis=0),
        }
    return out


def write_curves_csv(path: Path, cv: Mapping[str, Mapping[str, np.ndarray]]) -> None:
    """Long format: ``method, step, targets_found_mean, targets_found_std, coverage_*``."""
    cols = ["targets_found_mean", "targets_found_std", "coverage_mean", "coverage_std"]
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["method", "step", *cols])
        for name, d in cv.items():
            for k in range(len(d["coverage_mean"])):
                w.writerow([name, k, *(f"{float(d[c][k]):.6g}" for c in cols)])


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def write_json(path: Path, doc: Mapping[str, Any]) -> None:
    path.write_text(json.dumps(doc, indent=2, default=_json_default) + "\n")


def write_outputs(
    out_dir: str | Path,
    results: Mapping[str, Sequence[RunResult]],
    summary: Mapping[str, Any],
    scenario: ScenarioConfig,
) -> list[Path]:
    """Write summary.json, curves.csv and the plots into ``out_dir``; returns the paths."""
    from sitl_sim import plots

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cv = curves(results)
    paths = [out / "summary.json", out / "curves.csv"]
    write_json(paths[0], summary)
    write_curves_csv(paths[1], cv)
    paths.append(plots.plot_targets_found(cv, out / "targets_found.png", scenario.n_targets))
    paths.append(plots.plot_coverage(cv, out / "coverage.png"))
    name = "dmpc" if "dmpc" in results else next(iter(results))
    paths.append(
        plots.plot_trajectories(results[name][0], scenario, out / f"trajectories_{name}.png")
    )
    return paths


def sweep_weightings(
    search: SearchConfig,
    multipliers: Sequence[tuple[float, float, float]] = SWEEP_MULTIPLIERS,
) -> list[dict[str, float]]:
    """Absolute lambda weightings from multipliers of the configured ones."""
    base = (search.lambda_entropy, search.lambda_target, search.lambda_coop)
    out = []
    for me, mt, mc in multipliers:
        out.append(
            {
                "lambda_entropy": base[0] * me,
                "lambda_target": base[1] * mt,
                "lambda_coop": base[2] * mc,
            }
        )
    return out


def sweep_label(w: Mapping[str, float]) -> str:
    return "dmpc[e={lambda_entropy:g},t={lambda_target:g},c={lambda_coop:g}]".format(**w)


def sweep_tasks(
    scenario: ScenarioConfig,
    search: SearchConfig,
    weightings: Sequence[Mapping[str, float]],
    seeds: Iterable[int],
) -> list[Task]:
    """One ``dmpc`` task per (weighting, seed)."""
    seeds = list(seeds)
    tasks = []
    for w in weightings:
        cfg = dataclasses.replace(search, **w)
        cfg.check()
        tasks += [Task("dmpc", s, scenario, cfg, label=sweep_label(w)) for s in seeds]
    return tasks


def summarize_sweep(
    results: Mapping[str, Sequence[RunResult]],
    weightings: Sequence[Mapping[str, float]],
    baselines: Mapping[str, Any],
) -> dict[str, Any]:
    """``sweep.json``: one point per weighting plus the baselines' points."""
    points = []
    for w in weightings:
        s = summarize_method(results[sweep_label(w)])
        points.append(
            {
                **w,
                "targets_found_mean": s["targets_found"]["mean"],
                "targets_found_sem": s["targets_found"]["sem"],
                "coverage_mean": s["coverage"]["mean"],
                "coverage_sem": s["coverage"]["sem"],
                "decision_ms_p99": s["decision_ms"]["p99"],
            }
        )
    base = {
        name: {
            "targets_found_mean": s["targets_found"]["mean"],
            "targets_found_sem": s["targets_found"]["sem"],
            "coverage_mean": s["coverage"]["mean"],
            "coverage_sem": s["coverage"]["sem"],
        }
        for name, s in baselines.items()
    }
    return {"points": points, "methods": base}


def write_sweep(out_dir: str | Path, sweep: Mapping[str, Any]) -> list[Path]:
    """Write sweep.json, sweep.csv and sweep.png; returns the paths."""
    from sitl_sim import plots

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pj, pc = out / "sweep.json", out / "sweep.csv"
    write_json(pj, sweep)
    cols = [
        "lambda_entropy",
        "lambda_target",
        "lambda_coop",
        "targets_found_mean",
        "targets_found_sem",
        "coverage_mean",
        "coverage_sem",
        "decision_ms_p99",
    ]
    with pc.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for p in sweep["points"]:
            w.writerow([f"{float(p[c]):.6g}" for c in cols])
    return [pj, pc, plots.plot_sweep(sweep, out / "sweep.png")]


class Stopwatch:
    """Wall time of the whole bench (a measurement, reported as ``wall_s``)."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()

    def elapsed_s(self) -> float:
        return time.perf_counter() - self.t0
