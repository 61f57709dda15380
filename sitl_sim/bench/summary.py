"""The bench's figures: per-method statistics, paired comparisons, curves and output files.

:func:`summarize` reduces the runs to ``summary.json`` (targets found and coverage with
their standard errors, decision times, dmpc's margin over each method with the paired
standard error of the per-seed difference), :func:`curves` to the mean curves of Figs. 8-9,
and :func:`write_outputs` writes ``summary.json``, ``curves.csv`` and the PNG plots.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from autonomy.core.stats import percentiles
from protocol.config import to_dict
from protocol.jsonfile import write_json
from protocol.mission import ScenarioConfig
from protocol.search import SearchConfig
from sitl_sim import plots
from sitl_sim.fastsim import RunResult
from sitl_sim.truth.claims import mean_or_none, score_claims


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
    claims = [run_claims(r) for r in results]
    return {
        "n_runs": len(results),
        "seeds": [r.seed for r in results],
        "targets_found": _stats(found),
        "coverage": _stats(cov),
        "decision_ms": {**percentiles(dec_ms), "mean": float(dec_ms.mean())},
        "run_wall_s": _stats(np.array([r.wall_s for r in results])),
        # looks at cells outside the search area, over all runs (0: it kept to the area)
        "looks_outside_area": int(sum(r.looks_outside_area for r in results)),
        # the swarm's own confirmed targets against the truth (sitl_sim.truth.claims)
        "claims": {
            "n_claims_mean": float(np.mean([c["n_claims"] for c in claims])),
            "precision_mean": mean_or_none([c["precision"] for c in claims]),
            "recall_mean": mean_or_none([c["recall"] for c in claims]),
            "position_error_m_mean": mean_or_none(
                [(c["position_error_m"] or {}).get("mean") for c in claims]),
            "runs_with_claims": sum(1 for c in claims if c["n_claims"]),
            # distinct real targets the swarm confirmed, per run
            "confirmed_real_mean": float(np.mean([c["n_found_claimed"] for c in claims])),
        },
    }


def run_claims(r: RunResult) -> dict[str, Any]:
    """One run's confirmations scored against its targets' tracks."""
    return score_claims([(c.step, c.ix, c.iy) for c in r.confirmations], r.target_tracks_m,
                        r.found_step, r.cell_m)


def compare(summary_methods: Mapping[str, Any], ref: str = "dmpc") -> dict[str, Any]:
    """``ref`` against each other method: margin in targets found and its standard errors.

    ``se`` is the unpaired standard error of the difference of means,
    ``sqrt(sem_ref^2 + sem_other^2)``; ``beats`` = margin > se. When both methods ran on
    the same seeds (the same targets, report and target motion), ``se_paired`` is the
    standard error of the mean per-seed difference, ``beats_paired`` = margin >
    se_paired and ``firm`` = margin > 2 se_paired (the bar's test);
    ``wins``/``ties``/``losses`` count the seeds. Otherwise those are None.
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
                               "se_paired": None, "beats_paired": None, "firm": None,
                               "wins": None, "ties": None, "losses": None}
        if seeds_a is not None and seeds_a == s.get("seeds") and len(seeds_a) > 1:
            d = np.asarray(a["per_seed"]) - np.asarray(b["per_seed"])
            se_p = float(d.std(ddof=1) / math.sqrt(d.size))
            row.update(se_paired=se_p, beats_paired=bool(margin > se_p),
                       firm=bool(margin > 2.0 * se_p),
                       wins=int((d > 0).sum()), ties=int((d == 0).sum()),
                       losses=int((d < 0).sum()))
        out[name] = row
    return out


def coverage_limit(scenario: ScenarioConfig, area_cells: int | None = None) -> float:
    """The most of the area the UAVs could have seen at the end: each step a UAV sees at
    most one new footprint edge (``2 r + 1`` cells) beyond its first full footprint. Of
    the grid's cells, or of ``area_cells`` (a search area's)."""
    f = 2 * scenario.footprint_radius_cells + 1
    n_cells = scenario.shape[0] * scenario.shape[1] if area_cells is None else area_cells
    seen = scenario.n_uavs * (f * f + (scenario.steps - 1) * f)
    return min(1.0, seen / n_cells)


def summarize(
    results: Mapping[str, Sequence[RunResult]],
    *,
    scenario: ScenarioConfig,
    search: SearchConfig,
    wall_s: float,
    workers: int,
    area_cells: int | None = None,
) -> dict[str, Any]:
    """The ``summary.json`` document; ``area_cells``: the search area's cells (None: the
    whole grid; coverage and its limit are then of the grid)."""
    methods = {name: summarize_method(rs) for name, rs in results.items()}
    doc: dict[str, Any] = {
        "methods": methods,
        "dmpc_vs": compare({k: v for k, v in methods.items() if k != "oracle"}),
        "wall_s": float(wall_s),
        "workers": int(workers),
        "scenario": to_dict(scenario),
        "search": to_dict(search),
    }
    doc["coverage_limit"] = coverage_limit(scenario, area_cells)
    doc["area_cells"] = area_cells
    if "oracle" in methods:
        # each method's mean targets as a fraction of the ceiling's (sitl_sim.oracle)
        top = methods["oracle"]["targets_found"]["mean"]
        doc["fraction_of_oracle"] = {k: (v["targets_found"]["mean"] / top if top else None)
                                     for k, v in methods.items() if k != "oracle"}
    if "dmpc" in methods:
        d = methods["dmpc"]
        cl = d["claims"]
        frac = (doc.get("fraction_of_oracle") or {}).get("dmpc")
        beats2 = {k: v["firm"] for k, v in doc["dmpc_vs"].items()
                  if k in ("greedy", "dmpc-nopred")}
        doc["bar"] = {
            "dmpc_ge_95pct_of_oracle": None if frac is None else bool(frac >= 0.95),
            "dmpc_beats_greedy_and_nopred_by_2_paired_se": (
                all(bool(v) for v in beats2.values()) if beats2 else None),
            "dmpc_coverage_ge_0.42": d["coverage"]["mean"] >= 0.42,
            "dmpc_precision_ge_0.9": (None if cl["precision_mean"] is None
                                      else cl["precision_mean"] >= 0.9),
            "dmpc_recall_ge_0.8": (None if cl["recall_mean"] is None
                                   else cl["recall_mean"] >= 0.8),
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


def write_outputs(
    out_dir: str | Path,
    results: Mapping[str, Sequence[RunResult]],
    summary: Mapping[str, Any],
    scenario: ScenarioConfig,
) -> list[Path]:
    """Write summary.json, curves.csv and the plots into ``out_dir``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cv = curves(results)
    paths = [out / "summary.json", out / "curves.csv"]
    write_json(paths[0], summary, indent=2)
    write_curves_csv(paths[1], cv)
    paths.append(plots.plot_targets_found(cv, out / "targets_found.png", scenario.n_targets))
    paths.append(plots.plot_coverage(cv, out / "coverage.png"))
    paths.append(plots.plot_targets_vs_coverage(
        summary["methods"], out / "targets_vs_coverage.png",
        coverage_limit=summary.get("coverage_limit"), n_targets=scenario.n_targets))
    name = "dmpc" if "dmpc" in results else next(iter(results))
    paths.append(
        plots.plot_trajectories(results[name][0], scenario, out / f"trajectories_{name}.png")
    )
    return paths


