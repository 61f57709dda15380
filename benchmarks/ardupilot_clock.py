"""How far free-running real ArduPilot SITL instances drift apart, per speedup.

Starts ``--vehicles`` ArduPlane (or ArduCopter) instances at each ``--speedups`` value (one
group at a time, each instance in its own directory, SERIAL0 not waited for), asks each for
``SYSTEM_TIME`` at 5 Hz of its own time on SERIAL1, and records ``time_boot_ms`` against the
wall clock for ``--wall-s`` seconds after all have booted. Per speedup it prints each
instance's achieved speedup (the slope of its simulated time over wall time), and the
largest difference between two instances' simulated time elapsed since a common wall
instant (the drift a swarm clock would have to absorb), with the host's steal share, the
group's CPU time and a calibration figure from the same run. JSON to ``--out``.

    python benchmarks/ardupilot_clock.py --ardupilot-dir ../shared/ardupilot
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from protocol.mavlink.gcs import GroundStation  # noqa: E402
from sitl_sim.hostload import calibration_ms, cpu_share, read_cpu_times  # noqa: E402

HOME = "-35.363261,149.165230,584,353"


def _children_cpu_s(pids: list[int]) -> float:
    tot = 0.0
    tick = os.sysconf("SC_CLK_TCK")
    for pid in pids:
        try:
            f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            tot += (int(f[11]) + int(f[12])) / tick
        except (OSError, IndexError, ValueError):
            pass
    return tot


def run_group(ap_dir: Path, frame: str, n: int, speedup: float, wall_s: float,
              first_instance: int) -> dict:
    exe = ap_dir / ("arduplane" if frame == "plane" else "arducopter")
    parm = ap_dir / ("plane.parm" if frame == "plane" else "copter.parm")
    model = "plane" if frame == "plane" else "quad"
    procs, dirs, gcss = [], [], []
    try:
        for k in range(n):
            inst = first_instance + k
            d = Path(tempfile.mkdtemp(prefix=f"apclock{inst}-"))
            dirs.append(d)
            log = open(d / "ardupilot.log", "w")  # noqa: SIM115 - closed with the process
            procs.append(subprocess.Popen(
                [str(exe), "--model", model, "--speedup", f"{speedup:g}", f"-I{inst}",
                 "--sysid", str(inst + 1), "--defaults", str(parm), "--home", HOME,
                 "--serial0", "tcp:0", "-w"], cwd=d, stdout=log, stderr=subprocess.STDOUT,
                start_new_session=True))
        for k in range(n):
            inst = first_instance + k
            url = f"tcp:127.0.0.1:{5762 + 10 * inst}"
            deadline = time.monotonic() + 20.0
            while True:
                try:
                    gcs = GroundStation(url, kind=frame, target_system=inst + 1)
                    gcs.wait("HEARTBEAT", timeout_s=5.0)
                    break
                except Exception:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.3)
            gcs.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                        mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME, 200_000.0)
            gcss.append(gcs)
        cpu0 = read_cpu_times()
        pcpu0 = _children_cpu_s([p.pid for p in procs])
        t_end = time.monotonic() + wall_s
        samples: list[list[tuple[float, float]]] = [[] for _ in range(n)]
        while time.monotonic() < t_end:
            for k, gcs in enumerate(gcss):
                for m in gcs.pump(0.0):
                    if m.get_type() == "SYSTEM_TIME":
                        samples[k].append((time.monotonic(), m.time_boot_ms / 1000.0))
            time.sleep(0.02)
        pcpu = _children_cpu_s([p.pid for p in procs]) - pcpu0
        share = cpu_share(cpu0, read_cpu_times())
    finally:
        for g in gcss:
            g.close()
        for p in procs:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for p in procs:
            try:
                p.wait(5.0)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5.0)
    rates, series = [], []
    for s in samples:
        a = np.asarray(s, dtype=np.float64)
        if len(a) < 5:
            rates.append(None)
            series.append(None)
            continue
        slope = float(np.polyfit(a[:, 0] - a[0, 0], a[:, 1], 1)[0])
        rates.append(round(slope, 3))
        series.append(a)
    # drift: simulated time elapsed since a common wall instant, compared between instances
    drift = None
    ok = [a for a in series if a is not None]
    if len(ok) == n and n > 1:
        t0 = max(a[0, 0] for a in ok)
        t1 = min(a[-1, 0] for a in ok)
        grid = np.linspace(t0, t1, 200)
        el = np.array([np.interp(grid, a[:, 0], a[:, 1]) - np.interp(t0, a[:, 0], a[:, 1])
                       for a in ok])
        drift = float(np.max(el.max(axis=0) - el.min(axis=0)))
        window_wall = float(t1 - t0)
    return {"speedup": speedup, "vehicles": n, "frame": frame,
            "achieved_speedup": rates, "min_achieved": min(r for r in rates if r) if all(
                rates) else None,
            "max_drift_sim_s": None if drift is None else round(drift, 3),
            "window_wall_s": None if drift is None else round(window_wall, 1),
            "group_cpu_s": round(pcpu, 2), "cores_used": round(pcpu / wall_s, 2),
            "host_cpu": share, "samples": [len(s) for s in samples]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ardupilot-dir", default=os.environ.get("SWARM_ARDUPILOT_DIR",
                                                              "../shared/ardupilot"))
    ap.add_argument("--frame", choices=("plane", "copter"), default="plane")
    ap.add_argument("--vehicles", type=int, default=3)
    ap.add_argument("--speedups", default="1,5,10")
    ap.add_argument("--wall-s", type=float, default=40.0)
    ap.add_argument("--first-instance", type=int, default=20,
                    help="instance numbers (ports 5760+10I) start here")
    ap.add_argument("--out", default="")
    a = ap.parse_args(argv)
    ap_dir = Path(a.ardupilot_dir).resolve()
    cal0 = calibration_ms()
    out = {"calibration_ms_before": cal0, "groups": []}
    for sp in (float(x) for x in a.speedups.split(",")):
        g = run_group(ap_dir, a.frame, a.vehicles, sp, a.wall_s, a.first_instance)
        out["groups"].append(g)
        print(f"speedup {sp:g}: achieved {g['achieved_speedup']}, largest drift "
              f"{g['max_drift_sim_s']} s sim over {g['window_wall_s']} s wall, "
              f"{g['cores_used']} cores, host {g['host_cpu']}", flush=True)
    out["calibration_ms_after"] = calibration_ms()
    print(f"calibration {cal0} ms before, {out['calibration_ms_after']} ms after")
    if a.out:
        Path(a.out).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
