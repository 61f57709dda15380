"""Issue 14's faults, injected and measured: ``swarm sitl --hosts 3`` on the small scenario.

Each fault runs in its own launch on the same seed, beside a lossless run:

* ``loss10`` / ``loss30``: random loss of 10 % / 30 % of the packets on every host's link
  (iptables ``statistic``) from decision ``--at`` for ``--for`` decisions;
* ``partition``: host 2 cut off (iptables DROP) from ``--at`` for ``--for`` decisions;
* ``kill``: agent 1 SIGKILLed at ``--at`` (the launcher restarts it);
* ``vehicle_link``: agent 0's link to its vehicle cut (iptables in its host) for 60 s sim;
* ``world``: the world process (the clock master) SIGKILLed at ``--at``.

During each run it reads every agent's ``digest/*`` (the map's digest and, on the small
grid, the whole map as float32) and computes, per checkpoint, the largest difference
between two agents' maps. A row per fault: what happened, the largest divergence during the
fault and at the end, the decisions from the end of the fault until every map agreed again,
targets and coverage against the lossless run, restarts. Writes ``OUT/faults.json`` and
``docs/results/faults.md`` (``--md``). Root only (namespaces, iptables).

    python benchmarks/faults.py --out /tmp/faults --md docs/results/faults.md
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol.keys import KeySpace, Kind  # noqa: E402
from protocol.messages import MapDigest, decode  # noqa: E402
from sitl_sim.launch.config import SitlConfig  # noqa: E402
from sitl_sim.launch.netns import host_of  # noqa: E402
from sitl_sim.launch.run import SitlRun  # noqa: E402

FAULTS = ("lossless", "loss10", "loss30", "partition", "kill", "vehicle_link", "world")


class Digests:
    """Every agent's map per checkpoint step, from ``digest/*``."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.maps: dict[int, dict[int, np.ndarray]] = {}  # step -> uav -> coarse map

    def on_sample(self, sample: Any) -> None:
        try:
            m = decode(sample.payload.to_bytes())
        except Exception:  # noqa: BLE001 - a bad sample is not ours to judge here
            return
        if isinstance(m, MapDigest) and m.coarse is not None:
            with self.lock:
                self.maps.setdefault(int(m.step), {})[int(m.uav)] = np.asarray(m.coarse)

    def divergence(self, n: int) -> dict[int, float]:
        """step -> largest |p_a - p_b| over agent pairs, at steps every agent reported."""
        out = {}
        with self.lock:
            for s, by in sorted(self.maps.items()):
                if len(by) == n:
                    ms = list(by.values())
                    out[s] = float(max(np.abs(a - b).max() for a in ms for b in ms))
        return out


def _decisions(run: SitlRun) -> int:
    """The swarm's progress: the most decisions of an agent (a cut-off one does not count)."""
    dec = run.hub.progress.decisions() if run.hub else {}
    return max(dec.values(), default=0)


def _wait_decisions(run: SitlRun, k: int, done: threading.Event) -> bool:
    while not done.is_set():
        if _decisions(run) >= k:
            return True
        done.wait(0.05)
    return False


def one(fault: str, args: argparse.Namespace, base: int) -> dict[str, Any]:
    steps = args.steps
    cfg = SitlConfig(scenario=args.scenario, steps=steps, speedup=args.speedup, seed=args.seed,
                     hosts=3, out_dir=f"{args.out}/{fault}", gcs_udp="",
                     compare_fastsim=False, base_port=base, zenoh_port=base + 500,
                     max_wall_s=600.0)
    digests = Digests()
    what: list[str] = []
    t_fault: dict[str, int] = {}
    with SitlRun(cfg) as run:
        run.start()
        assert run.hub is not None and run.hosts is not None and run.sup is not None
        sub = run.hub.session.declare_subscriber(
            KeySpace(cfg.mission).wildcard(Kind.DIGEST), digests.on_sample)
        done = threading.Event()
        ends: list[str] = []

        def sup() -> None:
            ends.append(run.supervise(threading.Event()))
            done.set()

        threading.Thread(target=sup, daemon=True).start()
        h = run.hosts
        if fault != "lossless" and _wait_decisions(run, args.at, done):
            t_fault["start"] = _decisions(run)
            if fault in ("loss10", "loss30"):
                for k in range(h.n):
                    h.loss(k, 0.1 if fault == "loss10" else 0.3)
                what.append(f"{fault[4:]} % loss on every host's link")
            elif fault == "partition":
                h.partition(2)
                what.append("host 2 cut off")
            elif fault == "kill":
                run.sup.signal("agent1", signal.SIGKILL)
                what.append("agent1 SIGKILLed")
            elif fault == "vehicle_link":
                ns = h.names[host_of(0, h.n)]
                port = str(run.ports[0].companion_tcp)
                rules = [["INPUT", "-p", "tcp", "--dport", port, "-j", "DROP"],
                         ["INPUT", "-p", "tcp", "--sport", port, "-j", "DROP"]]
                for r in rules:
                    subprocess.run(["ip", "netns", "exec", ns, "iptables", "-I", *r], check=True)
                done.wait(60.0 / args.speedup)
                for r in rules:
                    subprocess.run(["ip", "netns", "exec", ns, "iptables", "-D", *r],
                                   check=False)
                what.append("agent0's vehicle link cut for 60 s sim")
            elif fault == "world":
                run.sup.signal("world", signal.SIGKILL)
                what.append("world SIGKILLed")
            if fault in ("loss10", "loss30", "partition"):
                _wait_decisions(run, args.at + args.duration, done)
                h.heal()
            t_fault["end"] = _decisions(run)
        done.wait(args.max_wall_s)
        sub.undeclare()
        rep = run.finish()
    div = digests.divergence(3)
    step_s = 25.0
    a, b = t_fault.get("start", 0), t_fault.get("end", 0)
    during = [v for s, v in div.items() if a <= s <= b + 20] if t_fault else []
    after = sorted(s for s, v in div.items() if s > b and v == 0.0) if t_fault else []
    bad_after = [s for s, v in div.items() if after and s > after[0] and v > 0]
    return {
        "fault": fault, "what": "; ".join(what) or "nothing", "ended_by": ends[:1],
        "fault_decisions": [a, b],
        "max_divergence_during": max(during, default=0.0),
        "divergence_end": rep.get("max_cim_divergence"),
        "reconverged_after_decisions": (0 if t_fault and max(during, default=0.0) == 0.0
                                        else (after[0] - b) if after and not bad_after
                                        else None),
        "targets_found": rep.get("targets_found"), "coverage": rep.get("coverage"),
        "restarts": rep.get("restarts", {}),
        "repairs": sum(int(x.get("counters", {}).get("refinalized", 0))
                       for x in _agents(cfg.out_dir)),
        "late": sum(int(x.get("late_observations", 0)) for x in _agents(cfg.out_dir)),
        "wall_s": rep.get("wall_s"), "step_s": step_s,
    }


def _agents(out: str) -> list[dict[str, Any]]:
    res = []
    for p in sorted(Path(out).glob("agent*.json")):
        try:
            res.append(json.loads(p.read_text()))
        except (OSError, ValueError):
            pass
    return res


def _dash(v: object) -> str:
    return "-" if v is None else str(v)


def _md(rows: list[dict[str, Any]], args: argparse.Namespace) -> str:
    base = next((r for r in rows if r["fault"] == "lossless"), None)
    lines = [
        "# Faults, injected and measured",
        "",
        f"`python benchmarks/faults.py --steps {args.steps} --at {args.at} --for "
        f"{args.duration} --scenario {args.scenario}` ({time.strftime('%Y-%m-%d')}): "
        f"`swarm sitl --hosts 3`, {args.scenario} scenario, seed {args.seed}, speedup "
        f"{args.speedup:g}. Divergence: the largest "
        "difference of two agents' maps at one checkpoint (float32 maps from `digest/*`); "
        "re-converged: decisions from the end of the fault to the first checkpoint after "
        "which every map agreed.",
        "",
        "| fault | what happened | max divergence during | divergence at end | "
        "re-converged after | targets (lossless) | coverage (lossless) | restarts | "
        "re-finalizations | late looks |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        bt = base["targets_found"] if base else None
        bc = base["coverage"] if base else None
        cov = f"{r['coverage']:.3f}" if r["coverage"] is not None else "n/a"
        lines.append(
            f"| {r['fault']} | {r['what']}; ended: {', '.join(r['ended_by']) or 'n/a'} | "
            f"{r['max_divergence_during']:.3g} | {r['divergence_end']} | "
            f"{_dash(r['reconverged_after_decisions'])} | {_dash(r['targets_found'])} ({bt}) | "
            f"{cov} ({bc:.3f}) | {r['restarts'] or 0} | {r['repairs']} | {r['late']} |"
            if bc is not None else f"| {r['fault']} | {r['what']} | | | | | | | | |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faults", default=",".join(FAULTS))
    ap.add_argument("--scenario", default="small", help="small | paper [%(default)s]")
    ap.add_argument("--steps", type=int, default=160)
    ap.add_argument("--at", type=int, default=30, help="decision at which a fault starts")
    ap.add_argument("--for", dest="duration", type=int, default=100,
                    help="decisions a loss or partition lasts")
    ap.add_argument("--speedup", type=float, default=100.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-wall-s", type=float, default=300.0)
    ap.add_argument("--out", default="faults-out")
    ap.add_argument("--md", default="")
    ap.add_argument("--md-from", default="", help="only write --md from this faults.json")
    args = ap.parse_args(argv)
    if args.md_from:
        Path(args.md).write_text(_md(json.loads(Path(args.md_from).read_text()), args))
        return 0
    rows = []
    for i, f in enumerate(args.faults.split(",")):
        print(f"[{time.strftime('%H:%M:%S')}] {f} ...", flush=True)
        r = one(f, args, 17000 + 40 * i)
        rows.append(r)
        print(json.dumps(r), flush=True)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    Path(args.out, "faults.json").write_text(json.dumps(rows, indent=1))
    if args.md:
        Path(args.md).write_text(_md(rows, args))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
