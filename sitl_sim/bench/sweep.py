"""The lambda sweep of ``swarm bench --sweep-lambda``: dmpc over a grid of index weightings.

One point per weighting (targets found against coverage) beside the methods' points;
written as ``sweep.json``, ``sweep.csv`` and ``sweep.png``.
"""

from __future__ import annotations

import csv
import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.jsonfile import write_json
from protocol.mission import ScenarioConfig
from protocol.search import SearchConfig
from sitl_sim import plots
from sitl_sim.bench.runner import Task
from sitl_sim.bench.summary import summarize_method
from sitl_sim.fastsim import RunResult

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
    area: NDArray[np.bool_] | None = None,
) -> list[Task]:
    """One ``dmpc`` task per (weighting, seed), in the search area ``area`` if given."""
    seeds = list(seeds)
    tasks = []
    for w in weightings:
        cfg = dataclasses.replace(search, lambda_entropy=w["lambda_entropy"],
                                  lambda_target=w["lambda_target"], lambda_coop=w["lambda_coop"])
        cfg.check()
        tasks += [Task("dmpc", s, scenario, cfg, label=sweep_label(w), area=area)
                  for s in seeds]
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
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pj, pc = out / "sweep.json", out / "sweep.csv"
    write_json(pj, sweep, indent=2)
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


