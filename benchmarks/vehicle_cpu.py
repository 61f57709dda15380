"""Bar (b): one vehicle at speedup 100 and default telemetry rates uses < 15 % of one core.

Starts ``swarm vehicle`` as a subprocess (default rates, UDP GCS stream on), connects one
ground station (:class:`~protocol.mavlink.gcs.GroundStation`) on SERIAL0 that reads and
parses everything, flies the vehicle (arm, takeoff, a guided setpoint it circles), then
measures the vehicle process's CPU time (``/proc/PID/stat`` utime+stime) over ``--duration``
wall seconds. Prints JSON.

``--clock zenoh`` (the default: how ``swarm sitl`` runs vehicles) runs a ClockMaster in
this process on a loopback Zenoh endpoint; the vehicle follows it and publishes its
VehicleTruth (default ``--truth-hz``), which this process subscribes to and counts.
``--clock local`` measures the vehicle on its own ScaledClock, no Zenoh.

    python benchmarks/vehicle_cpu.py --speedup 100 --duration 30
"""

from __future__ import annotations

import argparse
import json
import os
import selectors
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # a checkout, installed or not

from protocol import mavlink as pm
from protocol.clock import ScaledClock
from protocol.jsonfile import write_json
from protocol.keys import KeySpace
from protocol.mavlink import mavlink2
from protocol.mavlink.gcs import GroundStation, GroundStationTimeout
from protocol.shared_clock import ClockMaster
from protocol.zenoh_cfg import ZenohConfig, free_tcp_port, loopback_endpoint, open_session

REPO = Path(__file__).resolve().parents[1]


def cpu_s(pid: int) -> float:
    """CPU seconds (user + system) process ``pid`` has used so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def fly(gs: GroundStation, frame: str) -> Any:
    """GUIDED, arm, take off to 80 m; the vehicle's HOME_POSITION."""
    gs.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3, 20.0)
    for cmd, params in ((mavlink2.MAV_CMD_DO_SET_MODE, (1, pm.mode_number("GUIDED", frame))),
                        (mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1,)),
                        (mavlink2.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 80))):
        result = gs.command(cmd, *params, timeout_s=20.0)
        if result != mavlink2.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"command {cmd} refused (MAV_RESULT {result})")
    return gs.wait("HOME_POSITION", timeout_s=20.0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=100.0)
    ap.add_argument("--duration", type=float, default=30.0, help="wall seconds measured")
    ap.add_argument("--frame", default="plane", choices=("plane", "copter"))
    ap.add_argument("--no-gcs", action="store_true", help="without the UDP GCS stream")
    ap.add_argument("--clock", default="zenoh", choices=("zenoh", "local"),
                    help="shared clock + truth publishing (zenoh) or the vehicle's own clock")
    ap.add_argument("--truth-hz", type=float, default=None, help="vehicle --truth-hz")
    ap.add_argument("--out", help="write the JSON here too")
    a = ap.parse_args()
    cmd = [sys.executable, "-m", "autonomy.cli", "vehicle", "--base-port", "0",
           "--speedup", str(a.speedup), "--frame", a.frame]
    if a.no_gcs:
        cmd.append("--no-gcs")
    session = master = None
    truths = [0]
    if a.clock == "zenoh":
        ep = loopback_endpoint(free_tcp_port())
        session = open_session(ZenohConfig(mode="peer", listen=(ep,), multicast_scouting=False))
        keys = KeySpace("vcpu")
        master = ClockMaster(session, keys, ScaledClock(a.speedup), uav_ids=[0]).start()

        def _count(_sample) -> None:
            truths[0] += 1

        sub = session.declare_subscriber(keys.truth(0), _count)
        cmd += ["--clock", "zenoh", "--mission", "vcpu", "--zenoh-mode", "peer",
                "--zenoh-connect", ep, "--no-zenoh-multicast"]
        if a.truth_hz is not None:
            cmd += ["--truth-hz", str(a.truth_hz)]
    p = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, text=True)
    gs: GroundStation | None = None
    try:
        with selectors.DefaultSelector() as sel:
            sel.register(p.stdout, selectors.EVENT_READ)
            if not sel.select(15):
                print("benchmark: vehicle did not start", file=sys.stderr)
                return 2
        ports = json.loads(p.stdout.readline())["ports"]
        gs = GroundStation(f"tcp:127.0.0.1:{ports['serial0']}", kind=a.frame)
        try:
            home = fly(gs, a.frame)
        except (GroundStationTimeout, RuntimeError) as exc:
            print(f"benchmark: the vehicle did not fly: {exc}", file=sys.stderr)
            return 2
        lat, lon = home.latitude * 1e-7 + 0.02, home.longitude * 1e-7 + 0.02
        sp = pm.position_target_global_int(1, 1, lat, lon, 100.0)
        counts: dict[str, int] = {}
        t_boot: list[int] = []
        c0, w0, n0 = cpu_s(p.pid), time.monotonic(), truths[0]
        next_sp = w0
        while (now := time.monotonic()) - w0 < a.duration:
            if now >= next_sp:  # the companion's 1 Hz (sim) setpoint stream
                gs.send(sp)
                next_sp = now + 1.0 / a.speedup
            for m in gs.pump(0.002):
                t = m.get_type()
                counts[t] = counts.get(t, 0) + 1
                if t == "GLOBAL_POSITION_INT":
                    t_boot.append(m.time_boot_ms)
        c1, w1, n1 = cpu_s(p.pid), time.monotonic(), truths[0]
        wall = w1 - w0
        sim = (t_boot[-1] - t_boot[0]) / 1000.0 if len(t_boot) > 1 else 0.0
        res = {
            "speedup_requested": a.speedup, "frame": a.frame, "gcs_udp": not a.no_gcs,
            "wall_s": round(wall, 2), "vehicle_cpu_s": round(c1 - c0, 3),
            "cpu_fraction_of_one_core": round((c1 - c0) / wall, 4),
            "sim_s_seen": round(sim, 1), "achieved_speedup": round(sim / wall, 1),
            "msgs_per_wall_s": round(sum(counts.values()) / wall, 1),
            "gpi_rate_hz_sim": round((len(t_boot) - 1) / sim, 2) if sim else 0.0,
            "clock": a.clock, "truth_msgs_per_wall_s": round((n1 - n0) / wall, 1),
            "truth_rate_hz_sim": round((n1 - n0) / sim, 2) if sim else 0.0,
            "counts": counts, "bar": "< 0.15 of one core",
        }
        res["pass"] = bool(
            res["cpu_fraction_of_one_core"] < 0.15 and res["achieved_speedup"] > 0.95 * a.speedup
        )
        print(json.dumps(res, indent=2))
        if a.out:
            write_json(a.out, res, indent=2)
        return 0 if res["pass"] else 1
    finally:
        if gs is not None:
            gs.close()
        p.terminate()
        p.wait(10)
        if session is not None:
            sub.undeclare()
            master.close()
            session.close()


if __name__ == "__main__":
    raise SystemExit(main())
