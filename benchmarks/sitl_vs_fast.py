"""SITL against the fast simulation over several seeds (issue 4's bar), with its uncertainty.

Runs ``swarm sitl --scenario S --uavs 3 --steps N --seed s`` once per seed (each a full
multi-process swarm, ~5 min on the paper scenario at speedup 100), or, with ``--from DIR``,
reads the ``DIR/*/report.json`` of runs made before. Every report carries the fast
simulation's ``dmpc`` figures for its seed (``fastsim_dmpc``, the function ``swarm bench``
runs). Prints the per-seed table, the means, their ratio and the standard error of the
mean per-seed difference, and writes ``OUT/sitl_vs_fast.json``, ``.csv`` and ``.png``, and
``OUT/latency_vs_steal.png`` (each run's p99 against the CPU a hypervisor stole).

    python benchmarks/sitl_vs_fast.py --seeds 0-4 --out /tmp/svf
    python benchmarks/sitl_vs_fast.py --from /tmp/svf --out /tmp/svf
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import statistics
import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from tqdm import tqdm  # noqa: E402

FIELDS = ("seed", "targets_sitl", "targets_fast", "coverage_sitl", "coverage_fast",
          "max_cim_divergence", "d2s_p50_ms", "d2s_p99_ms", "min_separation_m",
          "separation_violations", "steal_pct", "wall_s")


def row_of(rep: dict) -> dict:
    """One table row from a ``report.json``."""
    if not isinstance(rep, dict):
        raise ValueError(f"report is a JSON {type(rep).__name__}, not an object")
    fast = rep.get("fastsim_dmpc") or {}
    d2s = rep.get("decision_to_setpoint_ms") or {}
    return {"seed": rep["seed"], "targets_sitl": rep["targets_found"],
            "targets_fast": fast.get("targets_found"), "coverage_sitl": rep["coverage"],
            "coverage_fast": fast.get("coverage"),
            "max_cim_divergence": rep.get("max_cim_divergence"),
            "d2s_p50_ms": d2s.get("p50"), "d2s_p99_ms": d2s.get("p99"),
            "min_separation_m": rep.get("min_separation_m"),
            "separation_violations": len(rep.get("separation_violations") or []),
            # CPU the hypervisor took from this VM during the search (latency includes it)
            "steal_pct": (rep.get("host_cpu") or {}).get("steal_pct"),
            "wall_s": rep.get("wall_s")}


def compare(rows: list[dict], key: str) -> dict:
    """Means, ratio and s.e. of the mean per-seed difference for ``targets``/``coverage``."""
    a = [r[f"{key}_sitl"] for r in rows]
    b = [r[f"{key}_fast"] for r in rows]
    d = [x - y for x, y in zip(a, b, strict=True)]
    se = statistics.stdev(d) / math.sqrt(len(d)) if len(d) > 1 else float("nan")
    mb = statistics.fmean(b)
    return {"sitl_mean": statistics.fmean(a), "fast_mean": mb,
            "ratio": statistics.fmean(a) / mb if mb else float("nan"),
            "diff_mean": statistics.fmean(d), "diff_se": se, "n": len(d)}


def plot(rows: list[dict], path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.2))
    for ax, key, label in ((axes[0], "targets", "targets found"),
                           (axes[1], "coverage", "coverage")):
        x = [r[f"{key}_fast"] for r in rows]
        y = [r[f"{key}_sitl"] for r in rows]
        lo, hi = min(x + y) * 0.8, max(x + y) * 1.15
        ax.fill_between([lo, hi], [0.9 * lo, 0.9 * hi], [1.1 * lo, 1.1 * hi], color="0.9",
                        label="±10 %")
        ax.plot([lo, hi], [lo, hi], "k-", lw=0.8)
        ax.scatter(x, y)
        for r, xi, yi in zip(rows, x, y, strict=True):
            ax.annotate(str(r["seed"]), (xi, yi), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
        mx, my = statistics.fmean(x), statistics.fmean(y)
        ax.scatter([mx], [my], marker="*", s=160, c="C3", label="mean")
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)
        ax.set_xlabel(f"fast simulation (dmpc) {label}")
        ax.set_ylabel(f"SITL {label}")
        ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"swarm sitl vs fast simulation, {len(rows)} seeds")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_latency(rows: list[dict], path: Path) -> None:
    """Each seed's decision-to-setpoint p99 against the CPU the hypervisor stole meanwhile."""
    pts = [(r["steal_pct"], r["d2s_p99_ms"], r["seed"]) for r in rows
           if r.get("steal_pct") is not None and r.get("d2s_p99_ms") is not None]
    if not pts:
        return
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    ax.scatter([p[0] for p in pts], [p[1] for p in pts])
    for x, y, seed in pts:
        ax.annotate(str(seed), (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.axhline(20.0, color="C3", lw=0.8, ls="--", label="20 ms goal")
    ax.set_xlabel("CPU stolen by the hypervisor during the search (%)")
    ax.set_ylabel("decision-to-setpoint p99 (ms)")
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"latency against steal, {len(pts)} SITL runs")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-4", help="first-last seed [0-4]")
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--frame", default="plane", choices=("plane", "copter"))
    ap.add_argument("--out", default="sitl-vs-fast", help="output directory")
    ap.add_argument("--from", dest="from_dir", default="",
                    help="read DIR/*/report.json instead of running")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.from_dir:
        reports = sorted(Path(a.from_dir).glob("*/report.json"))
    else:
        lo, _, hi = a.seeds.partition("-")
        seeds = range(int(lo), int(hi or lo) + 1)
        reports = []
        for s in tqdm(seeds, desc="sitl runs", unit="run"):
            run_dir = out / f"s{s}"
            cmd = [sys.executable, "-m", "autonomy.cli", "sitl", "--scenario", a.scenario,
                   "--uavs", "3", "--steps", str(a.steps), "--seed", str(s), "--out",
                   str(run_dir), "--no-progress", "--frame", a.frame]
            with open(out / f"s{s}.log", "w") as log:
                rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT)
            if rc != 0:
                tqdm.write(f"seed {s}: swarm sitl exited {rc}; see {out / f's{s}.log'}")
                continue
            reports.append(run_dir / "report.json")
    rows = []
    for p in reports:
        try:
            r = row_of(json.loads(p.read_text()))
            if None in (r["targets_fast"], r["coverage_fast"]):
                raise KeyError("fastsim_dmpc (run without --no-compare)")
        except (OSError, ValueError, KeyError, TypeError) as exc:
            print(f"skipping {p}: {type(exc).__name__}: {exc}", file=sys.stderr)
            continue
        rows.append(r)
    rows.sort(key=lambda r: r["seed"])
    if not rows:
        print("no reports", file=sys.stderr)
        return 1
    print(f"{'seed':>4} {'targets sitl/fast':>18} {'coverage sitl/fast':>19} {'div':>5} "
          f"{'d2s p99':>8} {'min sep':>8} {'viol':>4} {'steal':>5} {'wall':>6}")
    for r in rows:
        sep = r["min_separation_m"]
        print(f"{r['seed']:>4} {r['targets_sitl']:>8} / {r['targets_fast']:<7} "
              f"{r['coverage_sitl']:>9.3f} / {r['coverage_fast']:<7.3f} "
              f"{r['max_cim_divergence']:>5.1g} {r['d2s_p99_ms']:>6.1f}ms "
              f"{(sep if sep is not None else float('nan')):>6.0f} m "
              f"{r['separation_violations']:>4} "
              f"{(r['steal_pct'] if r['steal_pct'] is not None else float('nan')):>4.0f}% "
              f"{r['wall_s']:>5.0f}s")
    summary = {k: compare(rows, k) for k in ("targets", "coverage")}
    for k, c in summary.items():
        print(f"{k}: SITL mean {c['sitl_mean']:.3f}, fast mean {c['fast_mean']:.3f}, ratio "
              f"{c['ratio']:.3f} ({100 * (c['ratio'] - 1):+.1f} %), mean per-seed difference "
              f"{c['diff_mean']:+.3f} ± {c['diff_se']:.3f} (s.e., n {c['n']})")
    worst_div = max(r["max_cim_divergence"] for r in rows)
    worst_p99 = max(r["d2s_p99_ms"] for r in rows)
    seps = [r["min_separation_m"] for r in rows if r["min_separation_m"] is not None]
    print(f"max CIM divergence over runs {worst_div}; worst decision-to-setpoint p99 "
          f"{worst_p99:.1f} ms; closest approach over runs "
          f"{min(seps) if seps else float('nan'):.0f} m; separation violations "
          f"{sum(r['separation_violations'] for r in rows)}; wall per run max "
          f"{max(r['wall_s'] for r in rows):.0f} s")
    (out / "sitl_vs_fast.json").write_text(
        json.dumps({"rows": rows, "summary": summary}, indent=1) + "\n")
    with open(out / "sitl_vs_fast.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    plot(rows, out / "sitl_vs_fast.png")
    plot_latency(rows, out / "latency_vs_steal.png")
    print(f"wrote {out / 'sitl_vs_fast.json'}, .csv, .png and latency_vs_steal.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
