"""A SITL swarm of real ArduPilot vehicles against issue 22's bar, per frame.

For each ``--frames`` value it runs ``swarm sitl --autopilot ardupilot`` (3 real ArduCopters
on the bundled ``copter`` scenario, 3 real ArduPlanes on ``plane``) for ``--steps``
decisions per agent and checks, from the run's ``report.json``: every agent made the
decisions, the maps agree (divergence 0), every vehicle stayed in GUIDED through the search
(the agent resumed once and never paused), no guided command was refused or left
unanswered, the agents' stream requests were accepted, the closest approach (30 m copters,
100 m planes), and the share of decisions whose target cell the vehicle entered within the
step (>= 95 %). Prints each figure with the host's steal share and a calibration figure of
the same run; JSON (the bar and the run's reports) to ``--out``.

    SWARM_ARDUPILOT_DIR=../shared/ardupilot python benchmarks/sitl_ardupilot.py
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol.config import load  # noqa: E402
from sitl_sim.hostload import calibration_ms  # noqa: E402
from sitl_sim.launch.ap_vehicles import free_base_port  # noqa: E402
from sitl_sim.launch.config import SitlConfig  # noqa: E402
from sitl_sim.launch.ports import free_port_block  # noqa: E402
from sitl_sim.launch.run import SitlRun  # noqa: E402

#: closest approach the bar asks for, per frame (m)
MIN_SEPARATION_M = {"copter": 30.0, "plane": 100.0}
ENTERED_MIN = 0.95


def judge(rep: dict[str, Any], frame: str, steps: int) -> dict[str, Any]:
    """The bar's items, each with its value and whether it holds."""
    agents = rep.get("agents") or []
    sep = rep.get("min_separation_m")
    checks = {
        "decisions": ([a.get("decisions") for a in agents],
                      bool(agents) and all((a.get("decisions") or 0) >= steps for a in agents)),
        "divergence": (rep.get("max_cim_divergence"), rep.get("max_cim_divergence") == 0.0),
        "guided_throughout": ([(a.get("resumes"), a.get("pauses")) for a in agents],
                              all(a.get("resumes") == 1 and a.get("pauses") == 0
                                  for a in agents)),
        "guided_commands_ok": ([(a.get("commands_refused"), a.get("ack_lost"),
                                 a.get("speed_refused")) for a in agents],
                               all(a.get("commands_refused") == 0 and a.get("ack_lost") == 0
                                   and a.get("speed_refused") == 0 for a in agents)),
        "streams_ok": ([(a.get("streams_asked"), a.get("streams_refused"),
                         a.get("streams_unanswered")) for a in agents],
                       all((a.get("streams_asked") or 0) >= 2 and a.get("streams_refused") == 0
                           and a.get("streams_unanswered") == 0 for a in agents)),
        "closest_approach_m": (sep, sep is not None and sep >= MIN_SEPARATION_M[frame]),
        "cells_entered_frac": ([a.get("cells_entered_frac") for a in agents],
                               all((a.get("cells_entered_frac") or 0.0) >= ENTERED_MIN
                                   for a in agents)),
    }
    return {k: {"value": v, "ok": ok} for k, (v, ok) in checks.items()}


def run_frame(frame: str, steps: int, speedup: float, seed: int, out: Path,
              ardupilot_dir: str) -> dict[str, Any]:
    _base, zport = free_port_block(3)
    cfg = load(SitlConfig, None, {
        "scenario": frame, "frame": frame, "autopilot": "ardupilot",
        "ardupilot_dir": ardupilot_dir, "steps": steps, "speedup": speedup, "seed": seed,
        "out_dir": str(out), "base_port": free_base_port(3, 40), "zenoh_port": zport,
        "gcs_udp": "", "compare_fastsim": False})
    t0 = time.monotonic()
    with SitlRun(cfg, on_event=lambda m: print(f"  {frame}: {m}", flush=True)) as run:
        run.start()
        run.supervise()
        rep = run.finish()
    return {"frame": frame, "wall_s": round(time.monotonic() - t0, 1), "report": rep,
            "bar": judge(rep, frame, steps)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", default="copter,plane")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ardupilot-dir", default="")
    ap.add_argument("--out", default="")
    a = ap.parse_args(argv)
    cal0 = calibration_ms()
    results = []
    ok_all = True
    for frame in (f.strip() for f in a.frames.split(",") if f.strip()):
        d = Path(tempfile.mkdtemp(prefix=f"sitl-ap-{frame}-"))
        r = run_frame(frame, a.steps, a.speedup, a.seed, d, a.ardupilot_dir)
        results.append(r)
        rep = r["report"]
        print(f"{frame}: ended {rep.get('ended_by')!r}, {r['wall_s']} s wall, host CPU "
              f"{rep.get('host_cpu')}, run dir {d}")
        for k, v in r["bar"].items():
            ok_all &= v["ok"]
            print(f"  {'ok ' if v['ok'] else 'NO '} {k}: {v['value']}")
    cal1 = calibration_ms()
    print(f"calibration {cal0} ms before, {cal1} ms after")
    if a.out:
        Path(a.out).write_text(json.dumps({"calibration_ms": [cal0, cal1], "runs": results},
                                          indent=1, default=str))
    return 0 if ok_all else 1


if __name__ == "__main__":
    raise SystemExit(main())
