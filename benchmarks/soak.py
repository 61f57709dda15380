"""Issue 14's soak: a long ``swarm sitl`` run, every child's memory, descriptors and threads.

One launch of the ``small`` scenario for ``--steps`` decisions; every ``--every-s`` wall
seconds it reads each child's resident memory (``VmRSS``), open file descriptors and
threads from ``/proc``. Prints, per child, the values after the warm-up (``--warmup``,
a fraction of the run) and at the end, with the growth; writes the samples to
``OUT/soak.json``. The bar: resident memory grows less than 10 % after warm-up, descriptors
and threads stay flat.

    python benchmarks/soak.py --steps 5000 --out /tmp/soak
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl_sim.launch.config import SitlConfig  # noqa: E402
from sitl_sim.launch.run import SitlRun  # noqa: E402


def proc_sample(pid: int) -> dict[str, int] | None:
    """RSS (kB), open fds and threads of ``pid`` (None once it is gone)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None
    val = {k: int(v.split()[0]) for k, v in (ln.split(":", 1) for ln in status.splitlines()
                                             if ln.startswith(("VmRSS", "Threads")))}
    return {"rss_kb": val.get("VmRSS", 0), "fds": fds, "threads": val.get("Threads", 0)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--speedup", type=float, default=100.0)
    ap.add_argument("--every-s", type=float, default=5.0)
    ap.add_argument("--warmup", type=float, default=0.2,
                    help="fraction of the run before the reference sample [%(default)s]")
    ap.add_argument("--out", default="soak-out")
    args = ap.parse_args(argv)
    cfg = SitlConfig(scenario="small", steps=args.steps, speedup=args.speedup,
                     out_dir=args.out, gcs_udp="", compare_fastsim=False)
    samples: list[dict[str, object]] = []
    t0 = time.monotonic()
    with SitlRun(cfg) as run:
        run.start()
        sup = run.sup
        assert sup is not None and run.hub is not None
        names = [n for n in ("world", *(f"vehicle{i}" for i in range(run.n)),
                             *(f"agent{i}" for i in range(run.n)))]
        pids = {n: sup.pid(n) for n in names}
        pids["launcher"] = os.getpid()
        done = threading.Event()
        why: dict[str, str] = {}

        def supervise() -> None:
            why["ended_by"] = run.supervise(threading.Event())
            done.set()

        threading.Thread(target=supervise, daemon=True).start()
        while not done.wait(args.every_s):
            dec = run.hub.progress.decisions()
            row: dict[str, object] = {"wall_s": round(time.monotonic() - t0, 1),
                                      "decisions": min(dec.values(), default=0)}
            for n, pid in pids.items():
                row[n] = proc_sample(pid)
            samples.append(row)
            print(f"[{row['wall_s']:7.1f} s] decisions {row['decisions']:5d} "
                  + " ".join(f"{n}:{(row[n] or {}).get('rss_kb', 0) // 1024}M"
                             for n in pids), flush=True)
        rep = run.finish()
    ref_at = args.warmup * args.steps
    ref = next((s for s in samples if int(s["decisions"]) >= ref_at), samples[0])  # type: ignore[arg-type]
    last = samples[-2] if len(samples) > 1 else samples[-1]  # before the children stop
    out: dict[str, object] = {"steps": args.steps, "speedup": args.speedup,
                              "ended_by": why.get("ended_by"),
                              "reference": {"decisions": ref["decisions"]},
                              "end": {"decisions": last["decisions"]}, "children": {}}
    for n in pids:
        a, b = ref.get(n), last.get(n)
        if not a or not b:
            continue
        out["children"][n] = {  # type: ignore[index]
            "rss_kb": [a["rss_kb"], b["rss_kb"]],  # type: ignore[index]
            "rss_growth_pct": round(100.0 * (b["rss_kb"] / a["rss_kb"] - 1.0), 2),  # type: ignore[index]
            "fds": [a["fds"], b["fds"]], "threads": [a["threads"], b["threads"]],  # type: ignore[index]
        }
    out["decision_to_setpoint_ms"] = rep.get("decision_to_setpoint_ms")
    out["max_cim_divergence"] = rep.get("max_cim_divergence")
    Path(args.out).mkdir(parents=True, exist_ok=True)
    Path(args.out, "soak.json").write_text(json.dumps({"summary": out, "samples": samples},
                                                      indent=1))
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
