"""Issue 13's web-view bar: ``swarm sitl --view`` at speedup 100, watched by Chromium.

One ``swarm sitl`` launch with the live view; Debian's Chromium (playwright) opens the
page for the whole search. Prints (and writes ``OUT/view_bench.json``): the snapshots the
page received per second of wall time, the view process's CPU share over the search
(utime + stime from /proc, one core = 100 %), the decision-to-setpoint p99 and the
host's steal share; saves a screenshot (``--shot``, default ``OUT/view.png``).

    python benchmarks/view_sitl.py --scenario paper --steps 150 --out /tmp/view
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl_sim.launch.config import SitlConfig  # noqa: E402
from sitl_sim.launch.run import SitlRun  # noqa: E402


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--speedup", type=float, default=100.0)
    ap.add_argument("--port", type=int, default=8765)
    ap.add_argument("--out", default="view-bench")
    ap.add_argument("--shot", default=None)
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium") or "/usr/bin/chromium"
    cfg = SitlConfig(scenario=args.scenario, steps=args.steps, speedup=args.speedup,
                     out_dir=args.out, gcs_udp="", compare_fastsim=False, view_port=args.port)
    shot = Path(args.shot or Path(args.out) / "view.png")
    out: dict[str, object] = {"scenario": args.scenario, "steps": args.steps,
                              "speedup": args.speedup}
    with SitlRun(cfg) as run:
        run.start()  # before playwright: its sync API holds an event loop in this thread
        assert run.sup is not None
        pw_ctx = sync_playwright()
        pw = pw_ctx.start()
        vpid = run.sup.pid("view")
        browser = pw.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1400, "height": 760})
        page.goto(f"http://127.0.0.1:{args.port}/")
        c0, w0 = cpu_s(vpid), time.monotonic()
        page.wait_for_function("window.snapshots > 0", timeout=30000)
        done = threading.Event()
        result: dict[str, str] = {}

        def sup() -> None:
            result["why"] = run.supervise(threading.Event())
            done.set()

        th = threading.Thread(target=sup, daemon=True)
        th.start()
        shot_at = w0 + 0.7 * (args.steps * run.scenario.step_s / args.speedup)
        shot_taken = False
        while not done.wait(0.5):
            if not shot_taken and time.monotonic() >= shot_at:
                page.screenshot(path=str(shot))
                shot_taken = True
        n1, w1, c1 = page.evaluate("window.snapshots"), time.monotonic(), cpu_s(vpid)
        span_ms = page.evaluate("window.lastSnapshotAt - window.firstSnapshotAt")
        if not shot_taken:
            page.screenshot(path=str(shot))
        browser.close()
        pw_ctx.__exit__(None, None, None)
        rep = run.finish()
    out.update({
        "ended_by": result.get("why"),
        "snapshots_per_s": round((n1 - 1) / (span_ms / 1e3), 2),  # first to last, in the page
        "view_cpu_pct_of_a_core": round(100.0 * (c1 - c0) / (w1 - w0), 1),
        "watched_wall_s": round(w1 - w0, 1),
        "decision_to_setpoint_ms": rep.get("decision_to_setpoint_ms"),
        "host_cpu": rep.get("host_cpu"), "max_cim_divergence": rep.get("max_cim_divergence"),
        "screenshot": str(shot),
    })
    Path(args.out, "view_bench.json").write_text(json.dumps(out, indent=2))
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
