"""PNG figures of the bench (matplotlib, Agg backend): Figs. 7, 8, 9, targets found against
coverage with the ceiling, and the lambda sweep."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

if TYPE_CHECKING:  # pragma: no cover
    from protocol.mission import ScenarioConfig
    from sitl_sim.fastsim import RunResult

_STYLE: dict[str, dict[str, Any]] = {
    "dmpc": dict(color="tab:red", lw=2.0),
    "dmpc-nopred": dict(color="tab:blue", lw=1.5),
    "greedy": dict(color="tab:green", lw=1.5),
    "lawnmower": dict(color="tab:gray", lw=1.5, ls="--"),
    "oracle": dict(color="black", lw=1.0, ls=":"),
}


def _curve_plot(
    cv: Mapping[str, Mapping[str, np.ndarray]], key: str, ylabel: str, title: str, path: Path
) -> Path:
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for name, d in cv.items():
        mean = d[f"{key}_mean"]
        std = d[f"{key}_std"]
        steps = np.arange(1, len(mean) + 1)
        style = _STYLE.get(name, {})
        ax.plot(steps, mean, label=name, **style)
        ax.fill_between(steps, mean - std, mean + std, alpha=0.12, color=style.get("color"))
    ax.set_xlabel("step")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_targets_found(
    cv: Mapping[str, Mapping[str, np.ndarray]], path: str | Path, n_targets: int | None = None
) -> Path:
    """Mean distinct targets found vs step, one line per method (Fig. 8); band = +-1 std."""
    title = "targets found (mean over seeds)"
    if n_targets:
        title += f", of {n_targets}"
    return _curve_plot(cv, "targets_found", "distinct targets found", title, Path(path))


def plot_coverage(cv: Mapping[str, Mapping[str, np.ndarray]], path: str | Path) -> Path:
    """Mean coverage ratio vs step, one line per method (Fig. 9); band = +-1 std."""
    return _curve_plot(
        cv, "coverage", "cells observed / all cells", "coverage (mean over seeds)", Path(path)
    )


def plot_trajectories(run: RunResult, scenario: ScenarioConfig, path: str | Path) -> Path:
    """One run's UAV trajectories and target tracks over its final probability map (Fig. 7)."""
    path = Path(path)
    nx, ny = scenario.shape
    cell_km = scenario.cell_m / 1000.0
    fig, ax = plt.subplots(figsize=(7, 6.5), dpi=110)
    p = np.asarray(run.final_p)
    im = ax.imshow(
        np.log10(np.clip(p.T, 1e-6, 1.0)),
        origin="lower",
        extent=(0, nx * cell_km, 0, ny * cell_km),
        cmap="viridis",
        vmin=-6,
        vmax=0,
    )
    fig.colorbar(im, ax=ax, fraction=0.046, label="log10 p (final map)")
    tracks_km = np.asarray(run.target_tracks_m) / 1000.0
    for t in range(tracks_km.shape[1]):
        ax.plot(tracks_km[:, t, 0], tracks_km[:, t, 1], color="white", lw=0.8, alpha=0.8)
        found = run.found_step[t] >= 0
        ax.plot(
            tracks_km[-1, t, 0],
            tracks_km[-1, t, 1],
            marker="s",
            ms=6,
            mfc="yellow" if found else "none",
            mec="white",
            ls="none",
        )
    colors = ["tab:red", "tab:orange", "tab:pink", "tab:cyan", "tab:olive", "tab:brown"]
    for i in range(run.trajectories.shape[0]):
        xy = (run.trajectories[i] + 0.5) * cell_km
        ax.plot(xy[:, 0], xy[:, 1], lw=0.8, color=colors[i % len(colors)], label=f"UAV {i}")
        ax.plot(xy[0, 0], xy[0, 1], marker="^", color=colors[i % len(colors)], ms=8)
    rep = np.asarray(run.report_xy_m) / 1000.0
    ax.plot(rep[:, 0], rep[:, 1], "x", color="white", ms=6, label="report (t0)")
    n_found = int((run.found_step >= 0).sum())
    ax.set_title(
        f"{run.method}, seed {run.seed}: {n_found}/{len(run.found_step)} targets found, "
        f"coverage {run.coverage[-1]:.3f}"
    )
    ax.set_xlabel("x east [km]")
    ax.set_ylabel("y north [km]")
    ax.set_xlim(0, nx * cell_km)
    ax.set_ylim(0, ny * cell_km)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_sweep(sweep: Mapping[str, Any], path: str | Path) -> Path:
    """Targets found vs coverage: one point per dmpc weighting, beside the baselines."""
    path = Path(path)
    fig, ax = plt.subplots(figsize=(7, 5), dpi=110)
    pts = sweep["points"]
    if pts:
        x = np.array([p["coverage_mean"] for p in pts])
        y = np.array([p["targets_found_mean"] for p in pts])
        ax.errorbar(
            x,
            y,
            xerr=[p["coverage_sem"] for p in pts],
            yerr=[p["targets_found_sem"] for p in pts],
            fmt="o",
            color="tab:red",
            label="dmpc weightings",
        )
        for p in pts:
            ax.annotate(
                f"e{p['lambda_entropy']:g} t{p['lambda_target']:g} c{p['lambda_coop']:g}",
                (p["coverage_mean"], p["targets_found_mean"]),
                fontsize=6,
                xytext=(3, 3),
                textcoords="offset points",
            )
    for name, s in sweep.get("methods", {}).items():
        style = _STYLE.get(name, {})
        ax.errorbar(
            [s["coverage_mean"]],
            [s["targets_found_mean"]],
            xerr=[s["coverage_sem"]],
            yerr=[s["targets_found_sem"]],
            fmt="D" if name != "dmpc" else "*",
            ms=8,
            color=style.get("color", "k"),
            label=name,
        )
    ax.set_xlabel("coverage (mean, +-1 s.e.)")
    ax.set_ylabel("targets found (mean, +-1 s.e.)")
    ax.set_title("lambda sweep: targets found vs coverage")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_targets_vs_coverage(methods: Mapping[str, Any], path: str | Path, *,
                             coverage_limit: float | None = None,
                             n_targets: int | None = None) -> Path:
    """Each method's mean targets found against its mean coverage (+-1 s.e.), the ceiling
    (``oracle``) as a horizontal line, and the footprint's physical coverage limit."""
    path = Path(path)
    fig, ax = plt.subplots(figsize=(7, 5), dpi=110)
    for name, s in methods.items():
        tf, cv = s["targets_found"], s["coverage"]
        style = _STYLE.get(name, {})
        ax.errorbar([cv["mean"]], [tf["mean"]], xerr=[cv["sem"]], yerr=[tf["sem"]],
                    fmt="*" if name == "dmpc" else "o", ms=9, color=style.get("color", "k"),
                    label=f"{name} ({tf['mean']:.2f})")
        if name == "oracle":
            ax.axhline(tf["mean"], color="black", ls=":", lw=1.0,
                       label="ceiling: oracle (no flight constraints, exact belief)")
    if coverage_limit is not None:
        ax.axvline(coverage_limit, color="tab:purple", ls="--", lw=1.0,
                   label=f"coverage limit of the footprint ({coverage_limit:.3f})")
    ax.set_xlabel("coverage at the end (mean, +-1 s.e.)")
    ax.set_ylabel("distinct targets found (mean, +-1 s.e.)")
    n = next(iter(methods.values()))["n_runs"] if methods else 0
    title = f"targets found vs coverage, {n} seeds"
    if n_targets:
        title += f" ({n_targets} targets)"
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
