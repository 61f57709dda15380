"""Bar (a): three vehicles side by side, MAVSDK flies each, MAVProxy shows all three.

Starts three ``swarm vehicle`` processes (instances 0, 1, 2 of one SITL port block, at
``--speedup``), starts MAVProxy non-interactively against their SERIAL0 ports, then, over
their SERIAL1 ports, one MAVSDK 4.x instance per vehicle connects, reads its position, arms,
takes off and flies ``goto_location`` to a point ~1.4 km away until within ``--reach-m``.
Prints JSON (per-vehicle wall and sim times; per vehicle, whether MAVProxy detected it and
the position MAVProxy shows for it, cycling its console target with ``vehicle N``).

    python benchmarks/vehicle_swarm.py --speedup 20
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import queue
import selectors
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # a checkout, installed or not

import mavsdk
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from protocol.jsonfile import write_json
from sitl_sim.launch.ports import free_port_block

REPO = Path(__file__).resolve().parents[1]


class SetupError(Exception):
    """A vehicle or MAVProxy did not start."""


def start_vehicle(i: int, base: int, speedup: float, frame: str) -> tuple[subprocess.Popen, dict]:
    home = f"-35.363262,{149.165237 + 0.011 * i:.6f},584,0"
    cmd = [sys.executable, "-m", "autonomy.cli", "vehicle", "--instance", str(i), "--base-port",
           str(base), "--speedup", str(speedup), "--frame", frame, f"--home={home}", "--no-gcs"]
    p = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                         text=True)
    with selectors.DefaultSelector() as sel:
        sel.register(p.stdout, selectors.EVENT_READ)
        if not sel.select(15):
            p.terminate()
            raise SetupError(f"vehicle {i} did not start")
    return p, json.loads(p.stdout.readline())


def dist_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    dn = math.radians(lat2 - lat1) * 6371000.0
    de = math.radians(lon2 - lon1) * 6371000.0 * math.cos(math.radians(lat1))
    return math.hypot(dn, de)


async def fly_one(port: int, speedup: float, reach_m: float) -> dict:
    """MAVSDK on ``port``: connect, read the position, arm, take off, goto; the timings."""
    r: dict = {"port": port}
    t0 = time.monotonic()
    conf = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(conf) as sdk:
        await sdk.add_any_connection(f"tcpout://127.0.0.1:{port}")
        drone = await sdk.first_autopilot(timeout_s=10)
        if drone is None:
            return {**r, "error": "no autopilot"}
        tel, act = TelemetryAsync(drone), ActionAsync(drone)
        r["connected_wall_s"] = round(time.monotonic() - t0, 3)
        async for h in tel.subscribe_health():
            if h.is_global_position_ok and h.is_home_position_ok:
                break
        async for pos in tel.subscribe_position():
            start = pos
            break
        r["start"] = [start.latitude_deg, start.longitude_deg, start.absolute_altitude_m]
        await act.set_takeoff_altitude(50.0)
        await act.arm()
        r["armed_wall_s"] = round(time.monotonic() - t0, 3)
        await act.takeoff()
        async for pos in tel.subscribe_position():
            if pos.relative_altitude_m > 45.0:
                break
        r["airborne_wall_s"] = round(time.monotonic() - t0, 3)
        tgt = (start.latitude_deg + 0.01, start.longitude_deg + 0.01,
               start.absolute_altitude_m + 100.0)
        t_goto = time.monotonic()
        await act.goto_location(*tgt, 0.0)
        async for pos in tel.subscribe_position():
            d = dist_m(pos.latitude_deg, pos.longitude_deg, tgt[0], tgt[1])
            if d < reach_m and abs(pos.absolute_altitude_m - tgt[2]) < 3.0:
                r["reached"] = [pos.latitude_deg, pos.longitude_deg, pos.absolute_altitude_m]
                break
        r["goto_wall_s"] = round(time.monotonic() - t_goto, 3)
        r["goto_sim_s_est"] = round(r["goto_wall_s"] * speedup, 1)
        r["total_wall_s"] = round(time.monotonic() - t0, 3)
    return r


class Lines:
    def __init__(self, stream) -> None:
        self.q: queue.Queue[str] = queue.Queue()
        self.lines: list[str] = []
        threading.Thread(target=lambda: [self.q.put(x.rstrip()) for x in stream],
                         daemon=True).start()

    def drain(self, until: float) -> None:
        while time.monotonic() < until:
            try:
                self.lines.append(self.q.get(timeout=max(0.01, until - time.monotonic())))
            except queue.Empty:
                return


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=20.0)
    ap.add_argument("--frame", default="plane", choices=("plane", "copter"))
    ap.add_argument("--reach-m", type=float, default=300.0)
    ap.add_argument("--out")
    a = ap.parse_args()
    mavsdk.log_subscribe(lambda *args: True)
    base, _ = free_port_block(3)
    procs: list[subprocess.Popen] = []
    readies: list[dict] = []
    mp = None
    try:
        for i in range(3):
            p, ready = start_vehicle(i, base, a.speedup, a.frame)
            procs.append(p)
            readies.append(ready)
        exe = shutil.which("mavproxy.py")
        if not exe:
            raise SetupError("MAVProxy missing: pip install --no-deps 'MAVProxy==1.8.75'")
        state = tempfile.mkdtemp(prefix="mavproxy-swarm-")
        # MAVProxy's console follows one target vehicle; cycle it over the three and print
        # each one's GLOBAL_POSITION_INT as MAVProxy holds it
        cycle = ";".join(f"repeat add {0.9 + 0.1 * k} vehicle {k};"
                         f"repeat add {0.95 + 0.1 * k} status GLOBAL_POSITION_INT"
                         for k in (1, 2, 3))
        mp_cmd = [sys.executable, exe, "--non-interactive", f"--state-basedir={state}",
                  f"--cmd={cycle}"]
        mp_cmd += [f"--master=tcp:127.0.0.1:{r['ports']['serial0']}" for r in readies]
        mp = subprocess.Popen(mp_cmd, cwd=state, stdin=subprocess.DEVNULL,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              env={**os.environ, "MAVLINK20": "1"})
        mp_out = Lines(mp.stdout)
        t0 = time.monotonic()

        async def fly_all() -> list[dict]:
            return await asyncio.wait_for(asyncio.gather(
                *(fly_one(r["ports"]["serial1"], a.speedup, a.reach_m) for r in readies)), 120)

        flights = asyncio.run(fly_all())
        wall = time.monotonic() - t0
        mp_out.drain(time.monotonic() + 6.0)
        text = "\n".join(mp_out.lines)
        mp_pos: dict[int, tuple[float, float]] = {}
        current = 0
        for line in mp_out.lines:
            if line.startswith("Set vehicle "):
                current = int(line.split()[2])
            elif "GLOBAL_POSITION_INT {" in line and current:
                f = dict(kv.split(" : ") for kv in line.split("{", 1)[1].rstrip("}").split(", "))
                mp_pos[current] = (int(f["lat"]) * 1e-7, int(f["lon"]) * 1e-7)
        mp_seen = {}
        for k in (1, 2, 3):
            pos = mp_pos.get(k)
            reached = flights[k - 1].get("reached")
            mp_seen[f"sysid{k}"] = {
                "detected": f"Detected vehicle {k}:1" in text,
                "position": pos,
                # what MAVProxy shows vs where MAVSDK saw it arrive (it circles there)
                "m_from_mavsdk_fix": round(dist_m(pos[0], pos[1], reached[0], reached[1]))
                if pos and reached else None,
            }
        res = {
            "speedup": a.speedup, "frame": a.frame, "base_port": base,
            "ports": [r["ports"] for r in readies], "flights": flights,
            "all_reached": all("reached" in f for f in flights),
            "wall_s_all_three": round(wall, 2), "mavproxy": mp_seen,
            "mavproxy_output": mp_out.lines[:40],
        }
        res["pass"] = bool(res["all_reached"] and all(
            v["detected"] and v["m_from_mavsdk_fix"] is not None
            and v["m_from_mavsdk_fix"] < 1000 for v in mp_seen.values()))
        print(json.dumps(res, indent=2))
        if a.out:
            write_json(a.out, res, indent=2)
        return 0 if res["pass"] else 1
    except SetupError as exc:
        print(f"benchmark: {exc}", file=sys.stderr)
        return 2
    finally:
        if mp is not None:
            mp.terminate()
            try:
                mp.wait(10)
            except subprocess.TimeoutExpired:
                mp.kill()
        for p in procs:
            p.terminate()
            p.wait(10)


if __name__ == "__main__":
    raise SystemExit(main())
