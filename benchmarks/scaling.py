"""Cost and traffic against swarm size in the fast simulation: the locality of cooperation.

For each swarm size (default 3, 6, 12, 24, 48 UAVs) and each peer rule (``near``: the
planner weighs only the peers whose plans come within reach of its horizon,
``search.peer_locality = True``, the default; ``all``: every peer's plan is processed) it
runs dmpc in the fast simulation (:func:`sitl_sim.fastsim.run`) over ``--seeds`` seeds and
reports

* the per-agent decision time (the planner's wall time per decision: p50, p90, ms; its
  thread CPU time: p50), and the run's CPU time per decision (the whole step's work, the
  map's included, over the UAVs);
* the Zenoh bytes one UAV would publish per step: its CIM delta (its own looks of the step),
  its plan, one ``AgentState`` and a ``MapDigest`` every ``checkpoint_steps`` steps, each
  encoded with :func:`protocol.messages.encode` from the run's real plans and looks;
* targets found per UAV and per UAV-hour (``steps * step_s`` of flight per UAV);
* per size, the paired difference of targets found per UAV (near - all) over the seeds;
* the largest size's decision p50 over the smallest's (near peers), pooled and round by
  round (how far the host's load moved it).

The sizes run ``--rounds`` times, up and down in turn, and each size's decision times are
pooled over the rounds, so a change of the host's load falls on every size alike.

It writes ``scaling.json``, ``scaling.csv`` and ``scaling.png`` (decision CPU p50 and bytes
per UAV per step against swarm size) into ``--out``, and prints the host's steal share over the
run and the calibration kernel's time (:func:`sitl_sim.hostload.calibration_ms`) before and
after: the absolute times are this machine's at that moment; the ratios between sizes are
measured in the same run.

    python benchmarks/scaling.py --out docs/results/scaling --grid 160 --steps 100 --seeds 1
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from autonomy.agent.config import AgentConfig  # noqa: E402
from autonomy.agent.wire import delta_msg, plan_msg  # noqa: E402
from autonomy.core.observations import Observations  # noqa: E402
from autonomy.core.planner import Plan, warm_up  # noqa: E402
from protocol.messages import AgentState, AgentStatus, MapDigest, encode  # noqa: E402
from protocol.mission import resolve_mission  # noqa: E402
from protocol.search import SearchConfig  # noqa: E402
from sitl_sim import fastsim  # noqa: E402
from sitl_sim.hostload import calibration_ms, cpu_share, read_cpu_times  # noqa: E402

RULES = {"near": True, "all": False}


class Traffic:
    """Bytes the UAVs would publish, summed over a run (``on_step`` of the fast simulation)."""

    def __init__(self, step_s: float, checkpoint_steps: int) -> None:
        self.step_s = step_s
        self.checkpoint_steps = checkpoint_steps
        self.bytes = 0
        self.uav_steps = 0
        state = AgentState(uav=0, step=0, sim_time_us=0, lat_e7=0, lon_e7=0, alt_m=0.0,
                           cell=(0, 0), heading=0, status=AgentStatus.SEARCHING, armed=True,
                           guided=True, flight_mode=15)
        self.state_b = len(encode(state))
        self.digest_b = len(encode(MapDigest(uav=0, step=0, digest=bytes(16))))

    def __call__(self, k: int, plans: Mapping[int, Plan], looks: Observations) -> None:
        for u, p in plans.items():
            own = looks.select(looks.uav == u)
            b = len(encode(plan_msg(p))) + self.state_b
            if len(own):
                b += len(encode(delta_msg(u, k, k * self.step_s, own)))
            if k % self.checkpoint_steps == 0:
                b += self.digest_b
            self.bytes += b
            self.uav_steps += 1

    @property
    def per_uav_step(self) -> float:
        return self.bytes / max(self.uav_steps, 1)


def run_size(n_uavs: int, rule: str, seeds: list[int], grid: int, steps: int,
             scenario: str) -> dict[str, Any]:
    """One swarm size under one peer rule over ``seeds``: the decisions' times as arrays
    (``_dec_ms``, ``_cpu_ms``, merged over rounds by :func:`merge`) and the figures."""
    m = resolve_mission(scenario, scenario_set={"n_uavs": n_uavs, "grid": [grid, grid],
                                                "steps": steps}, search_set={})
    search = dataclasses.replace(m.search, peer_locality=RULES[rule])
    sc = m.scenario
    dec: list[np.ndarray] = []
    dec_cpu: list[np.ndarray] = []
    found: list[float] = []
    cpu_s = 0.0
    traffic = Traffic(sc.step_s, AgentConfig().checkpoint_steps)
    for i, seed in enumerate(seeds):
        t0 = time.process_time()
        r = fastsim.run("dmpc", sc, search, seed, on_step=traffic if i == 0 else None)
        cpu_s += time.process_time() - t0
        dec.append(r.decision_s)
        assert r.decision_cpu_s is not None
        dec_cpu.append(r.decision_cpu_s)
        found.append(float(r.targets_found[-1]))
        print(f"scaling: {n_uavs} UAVs, {rule} peers, seed {seed}: {int(found[-1])} found, "
              f"decision p50 {np.median(r.decision_s) * 1e3:.3f} ms ({i + 1}/{len(seeds)})",
              file=sys.stderr, flush=True)
    d_ms = np.concatenate(dec) * 1e3
    c_ms = np.concatenate(dec_cpu) * 1e3
    uav_h = n_uavs * steps * sc.step_s / 3600.0
    return {
        "n_uavs": n_uavs, "rule": rule, "seeds": seeds, "grid": grid, "steps": steps,
        "_dec_ms": d_ms, "_cpu_ms": c_ms, "_run_cpu_s": cpu_s,
        "decision_ms_p50": float(np.percentile(d_ms, 50)),
        "decision_ms_p90": float(np.percentile(d_ms, 90)),
        "decision_cpu_ms_p50": float(np.percentile(c_ms, 50)),
        "cpu_ms_per_decision": 1e3 * cpu_s / d_ms.size,
        "bytes_per_uav_step": traffic.per_uav_step,
        "targets_found": found,
        "targets_per_uav": float(np.mean(found)) / n_uavs,
        "targets_per_uav_hour": float(np.mean(found)) / uav_h,
    }


def merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Two rounds of the same size and rule: the decisions' times pooled (the search's
    figures are the same: the runs are deterministic)."""
    d = np.concatenate([a["_dec_ms"], b["_dec_ms"]])
    c = np.concatenate([a["_cpu_ms"], b["_cpu_ms"]])
    cpu_s = a["_run_cpu_s"] + b["_run_cpu_s"]
    return {**a, "_dec_ms": d, "_cpu_ms": c, "_run_cpu_s": cpu_s,
            "decision_ms_p50": float(np.percentile(d, 50)),
            "decision_ms_p90": float(np.percentile(d, 90)),
            "decision_cpu_ms_p50": float(np.percentile(c, 50)),
            "cpu_ms_per_decision": 1e3 * cpu_s / d.size}


def paired(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per size: mean and standard error of (near - all) targets found per UAV, by seed."""
    out: dict[str, Any] = {}
    by = {(r["n_uavs"], r["rule"]): r for r in rows}
    for (n, rule), r in sorted(by.items()):
        if rule != "near" or (n, "all") not in by:
            continue
        d = (np.array(r["targets_found"]) - np.array(by[(n, "all")]["targets_found"])) / n
        se = float(d.std(ddof=1) / math.sqrt(d.size)) if d.size > 1 else 0.0
        out[str(n)] = {"mean_diff_per_uav": float(d.mean()), "se": se, "n_seeds": int(d.size),
                       "seeds_equal": int((d == 0).sum())}
    return out


def plot(rows: list[dict[str, Any]], path: Path) -> Path | None:
    """Decision p50 and bytes per UAV per step against swarm size, one line per rule."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax2 = ax.twinx()
    for rule, style in (("near", "-o"), ("all", "--s")):
        rs = sorted((r for r in rows if r["rule"] == rule), key=lambda r: r["n_uavs"])
        if rs:
            n = [r["n_uavs"] for r in rs]
            ax.plot(n, [r["decision_cpu_ms_p50"] for r in rs], style, color="C0",
                    label=f"decision CPU p50 ({rule} peers)")
            if rule == "near":
                ax2.plot(n, [r["bytes_per_uav_step"] for r in rs], ":^", color="C1",
                         label="bytes per UAV per step")
    ax.set_xscale("log", base=2)
    sizes = sorted({r["n_uavs"] for r in rows})
    ax.set_xticks(sizes, [str(n) for n in sizes])
    ax.set_xlabel("UAVs")
    ax.set_ylabel("decision CPU p50 (ms)", color="C0")
    ax2.set_ylabel("Zenoh bytes per UAV per step", color="C1")
    ax.set_ylim(bottom=0)
    ax2.set_ylim(bottom=0)
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], loc="lower right", fontsize=8)
    ax.set_title("dmpc in the fast simulation: cost and traffic per UAV")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="3,6,12,24,48", help="swarm sizes [%(default)s]")
    ap.add_argument("--rules", default="near,all", help="peer rules: near, all [%(default)s]")
    ap.add_argument("--grid", type=int, default=160, help="grid N (N x N cells) [%(default)s]")
    ap.add_argument("--steps", type=int, default=100, help="steps per run [%(default)s]")
    ap.add_argument("--seeds", type=int, default=1, help="seeds 0..S-1 [%(default)s]")
    ap.add_argument("--rounds", type=int, default=2,
                    help="rounds over the sizes, alternating order [%(default)s]")
    ap.add_argument("--scenario", default="paper", help="bundled scenario [%(default)s]")
    ap.add_argument("--out", default="scaling-out", help="output directory [%(default)s]")
    a = ap.parse_args(argv)
    sizes = [int(x) for x in a.sizes.split(",") if x.strip()]
    rules = [x.strip() for x in a.rules.split(",") if x.strip()]
    bad = [r for r in rules if r not in RULES]
    if bad:
        ap.error(f"unknown rules {bad}; known: {list(RULES)}")
    seeds = list(range(a.seeds))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    cal0, h0, c0, t0 = calibration_ms(), read_cpu_times(), os.times(), time.perf_counter()
    warm_up((a.grid, a.grid), SearchConfig())  # the planner's tables before any timing
    got: dict[tuple[int, str], dict[str, Any]] = {}
    per_round: dict[tuple[int, str], list[float]] = {}  # each round's decision p50 (ms)
    for k in range(a.rounds):  # sizes up, then down, ...: the host's load falls on all
        for n in sizes if k % 2 == 0 else sizes[::-1]:
            for rule in rules:
                r = run_size(n, rule, seeds, a.grid, a.steps, a.scenario)
                per_round.setdefault((n, rule), []).append(r["decision_ms_p50"])
                got[(n, rule)] = r if (n, rule) not in got else merge(got[(n, rule)], r)
    rows = [got[(n, rule)] for n in sizes for rule in rules]
    for r in rows:
        n, rule = r["n_uavs"], r["rule"]
        print(f"{n:3d} UAVs, {rule:4s} peers: decision p50 {r['decision_ms_p50']:.3f} ms "
              f"(p90 {r['decision_ms_p90']:.3f}; CPU p50 {r['decision_cpu_ms_p50']:.3f}), "
              f"run CPU {r['cpu_ms_per_decision']:.3f} ms per decision, "
              f"{r['bytes_per_uav_step']:.0f} B per UAV per step, "
              f"{r['targets_per_uav']:.3f} targets per UAV "
              f"({r['targets_per_uav_hour']:.3f} per UAV-hour)", flush=True)
    wall = time.perf_counter() - t0
    c1, h1, cal1 = os.times(), read_cpu_times(), calibration_ms()
    share = cpu_share(h0, h1) or {}
    doc: dict[str, Any] = {
        "rows": rows, "paired_near_minus_all": paired(rows),
        "timing": {"wall_s": round(wall, 2), "cpu_s": round(c1.user + c1.system - c0.user
                                                            - c0.system, 2),
                   "host_cpu": share, "calibration_ms": [cal0, cal1]},
        "command": " ".join(["python", "benchmarks/scaling.py", *(argv or sys.argv[1:])]),
    }
    near = {r["n_uavs"]: r for r in rows if r["rule"] == "near"}
    if near:
        lo, hi = near[min(near)], near[max(near)]
        doc["p50_ratio_largest_to_smallest"] = hi["decision_ms_p50"] / lo["decision_ms_p50"]
        doc["cpu_p50_ratio_largest_to_smallest"] = (hi["decision_cpu_ms_p50"]
                                                    / lo["decision_cpu_ms_p50"])
        # the same ratio round by round: how much the host's load moved it
        rr = [h / lo_ for h, lo_ in zip(per_round[(hi["n_uavs"], "near")],
                                         per_round[(lo["n_uavs"], "near")], strict=True)]
        doc["p50_ratio_per_round"] = [round(x, 3) for x in rr]
        print(f"decision p50 at {hi['n_uavs']} UAVs / at {lo['n_uavs']}: wall "
              f"{doc['p50_ratio_largest_to_smallest']:.2f}, CPU "
              f"{doc['cpu_p50_ratio_largest_to_smallest']:.2f}; round by round "
              f"{', '.join(f'{x:.2f}' for x in rr)} (median {float(np.median(rr)):.2f})")
    for n, v in doc["paired_near_minus_all"].items():
        print(f"{n} UAVs: targets per UAV near - all {v['mean_diff_per_uav']:+.4f} (s.e. "
              f"{v['se']:.4f}, {v['seeds_equal']} of {v['n_seeds']} seeds equal)")
    print(f"wall {wall:.1f} s, host steal {share.get('steal_pct', 'n/a')} %, calibration "
          f"{cal0} / {cal1} ms (before / after)")
    for r in rows:
        for k in ("_dec_ms", "_cpu_ms", "_run_cpu_s"):
            r.pop(k)
    (out / "scaling.json").write_text(json.dumps(doc, indent=1))
    cols = ["n_uavs", "rule", "decision_ms_p50", "decision_ms_p90", "decision_cpu_ms_p50",
            "cpu_ms_per_decision",
            "bytes_per_uav_step", "targets_per_uav", "targets_per_uav_hour"]
    with (out / "scaling.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow([f"{r[c]:.6g}" if isinstance(r[c], float) else r[c] for c in cols])
    png = plot(rows, out / "scaling.png")
    print("wrote " + ", ".join(str(p) for p in (out / "scaling.json", out / "scaling.csv", png)
                               if p is not None))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
