"""How late the agent notices a fence that a ground station stores on a real ArduPilot.

Starts one real ArduPlane or ArduCopter SITL (``--frame``, at ``--speedup``; 1 is real time,
as flown), a scripted ground station on SERIAL0 and the agent's own vehicle link
(:class:`autonomy.agent.link.VehicleLink`, with the agent's default configuration: the
fallback poll every 10 s) on SERIAL1, where ``swarm agent`` has it. It then stores
``--changes`` fences one after the other, ``--gap-s`` wall seconds apart (a polygon of
``--vertices`` corners, of a new size each time; every third change a clear), and times each
from the ground station's MISSION_ACK to the link handing the fence on (``on_fence``).
Prints each delay, the median and largest of the uploads and of the clears, what started
the link's downloads (ArduPilot's announcements, polls), the host's busy and steal shares
and a calibration figure of the same run; JSON to ``--out``.

    SWARM_ARDUPILOT_DIR=../shared/ardupilot python benchmarks/fence_notice.py --frame plane
"""

from __future__ import annotations

import argparse
import json
import math
import select
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from autonomy.agent.config import AgentConfig  # noqa: E402
from autonomy.agent.counters import AgentCounters  # noqa: E402
from autonomy.agent.link import VehicleLink  # noqa: E402
from protocol.mavlink import mavlink2  # noqa: E402
from protocol.mavlink.gcs import GroundStation  # noqa: E402
from sitl_sim.ardupilot import DEFAULT_HOME, ArduPilotInstance, find_binaries, free_instance  # noqa: E402
from sitl_sim.hostload import calibration_ms, cpu_share, read_cpu_times  # noqa: E402

M = mavlink2
FENCE = M.MAV_MISSION_TYPE_FENCE


def polygon(sysid: int, radius_m: float, vertices: int) -> list[Any]:
    """A regular inclusion polygon of ``vertices`` corners ``radius_m`` round ArduPilot's
    home."""
    lat0, lon0 = DEFAULT_HOME[0], DEFAULT_HOME[1]
    out = []
    for k in range(vertices):
        a = 2.0 * math.pi * k / vertices
        lat = lat0 + math.degrees(radius_m * math.cos(a) / 6371000.0)
        lon = lon0 + math.degrees(radius_m * math.sin(a)
                                  / (6371000.0 * math.cos(math.radians(lat0))))
        out.append(M.MAVLink_mission_item_int_message(
            sysid, 1, k, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 0, 1,
            float(vertices), 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0, FENCE))
    return out


class LinkLoop:
    """The agent's vehicle link, read in a thread as the agent's loop reads it; the wall
    time of each fence it hands on."""

    def __init__(self, url: str, sysid: int) -> None:
        self.counters = AgentCounters()
        self.handed: list[tuple[float, int, int]] = []  # wall, fence id, items
        self.link = VehicleLink(url, AgentConfig(), uav=0, sysid=sysid, counters=self.counters,
                                on_position=lambda _p: None, on_pause=lambda: None,
                                on_fence=lambda fid, items: self.handed.append(
                                    (time.monotonic(), fid, len(items))))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.link.connect(time.monotonic())
            fd = self.link.fileno()
            if fd is not None:
                select.select([fd], [], [], 0.005)
            else:
                time.sleep(0.005)
            self.link.poll(time.monotonic())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.link.close()


def wait(pred: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise SystemExit(f"timed out: {what}")
        time.sleep(0.001)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frame", choices=("plane", "copter"), default="plane")
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--changes", type=int, default=12)
    ap.add_argument("--vertices", type=int, default=4)
    ap.add_argument("--gap-s", type=float, default=1.5,
                    help="wall seconds between a change handed on and the next one")
    ap.add_argument("--ardupilot-dir", default=None, help="default: $SWARM_ARDUPILOT_DIR")
    ap.add_argument("--out", default=None, help="JSON file")
    a = ap.parse_args(argv)
    binaries = find_binaries(a.ardupilot_dir)
    cal0 = calibration_ms()
    with tempfile.TemporaryDirectory(prefix="fence_notice_") as tmp:
        inst = ArduPilotInstance(binaries, a.frame, free_instance(60), Path(tmp),
                                 speedup=a.speedup).start()
        loop = LinkLoop(inst.url("serial1"), inst.sysid)
        g = GroundStation(inst.url("serial0"), kind=a.frame, target_system=inst.sysid)
        try:
            g.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                               0, 3))
            fc = loop.counters.fence
            wait(lambda: fc.fence_downloads >= 1, 60, "the link's first fence download")
            cpu0 = read_cpu_times()
            rows: list[dict[str, Any]] = []
            for k in range(a.changes):
                g.pump(0.0)
                n = len(loop.handed)
                if k % 3 == 2:
                    what = "clear"
                    g.send(M.MAVLink_mission_clear_all_message(inst.sysid, 1, FENCE))
                    result = int(g.wait("MISSION_ACK", lambda m: m.mission_type == FENCE,
                                        10).type)
                else:
                    r_m = 1000.0 + 250.0 * k
                    what = f"{a.vertices}-gon {r_m:.0f} m"
                    result = g.upload_plan(FENCE, polygon(inst.sysid, r_m, a.vertices), 10)
                t_ack = time.monotonic()
                if result != M.MAV_MISSION_ACCEPTED:
                    raise SystemExit(f"change {k} ({what}): MISSION_ACK {result}")
                wait(lambda n=n: len(loop.handed) > n, 30, f"change {k} handed on")
                delay_ms = (loop.handed[-1][0] - t_ack) * 1000.0
                rows.append({"change": what, "notice_ms": round(delay_ms, 1),
                             "fence_id": loop.handed[-1][1], "items": loop.handed[-1][2]})
                print(f"{k:2d} {what:16s} noticed {delay_ms:7.1f} ms after the MISSION_ACK")
                t_next = time.monotonic() + a.gap_s
                while time.monotonic() < t_next:
                    g.pump(0.05)
            cpu = cpu_share(cpu0, read_cpu_times())
        finally:
            g.close()
            loop.close()
            inst.stop()
    ups = [r["notice_ms"] for r in rows if r["change"] != "clear"]
    clears = [r["notice_ms"] for r in rows if r["change"] == "clear"]
    out = {"frame": a.frame, "speedup": a.speedup, "vertices": a.vertices, "changes": rows,
           "upload_median_ms": statistics.median(ups), "upload_max_ms": max(ups),
           "clear_median_ms": statistics.median(clears) if clears else None,
           "clear_max_ms": max(clears) if clears else None,
           "announcements": fc.fence_announcements, "polls": fc.fence_polls,
           "downloads": fc.fence_downloads, "failures": fc.fence_download_failures,
           "cpu": cpu, "calibration_ms_before": cal0, "calibration_ms_after": calibration_ms()}
    share = f"busy {cpu['busy_pct']:.0f} %, steal {cpu['steal_pct']:.1f} %" if cpu else "n/a"
    print(f"{a.frame} at speedup {a.speedup:g}, {a.vertices} vertices: uploads median "
          f"{out['upload_median_ms']:.1f} ms, largest {out['upload_max_ms']:.1f} ms "
          f"({len(ups)}); clears median {out['clear_median_ms']} ms, largest "
          f"{out['clear_max_ms']} ms ({len(clears)}); downloads {fc.fence_downloads} "
          f"({fc.fence_announcements} announcements, {fc.fence_polls} polls, "
          f"{fc.fence_download_failures} failed); host {share}; calibration "
          f"{cal0} / {out['calibration_ms_after']} ms")
    if a.out:
        Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
