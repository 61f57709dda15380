"""Issue 13's search-area bar: a fence drawn mid-run with MAVSDK, on a real SITL swarm.

One ``swarm sitl`` launch; once every agent has made ``--at`` decisions, MAVSDK's
``Geofence.upload_geofence`` uploads a polygon covering the western half of the grid to
vehicle 0. Prints (and writes to ``OUT/area_bench.json``) the report's ``area`` figures --
the agreed step, decision points outside the area after it, the area's coverage per step
before and after -- with the CIM divergence, the decision-to-setpoint p99 and the host's
CPU steal share over the run.

    python benchmarks/sitl_area.py --scenario paper --steps 200 --at 60 --out /tmp/area
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl_sim.launch.config import SitlConfig  # noqa: E402
from sitl_sim.launch.run import SitlRun  # noqa: E402


def west_half(frame) -> list[tuple[float, float]]:  # noqa: ANN001
    w_m, h_m = frame.shape[0] * frame.cell_m, frame.shape[1] * frame.cell_m
    out = []
    for n, e in ((-100.0, -100.0), (-100.0, w_m / 2), (h_m + 100.0, w_m / 2),
                 (h_m + 100.0, -100.0)):
        lat, lon, _ = frame.ned_to_latlon(n, e, 0.0)
        out.append((float(lat), float(lon)))
    return out


async def upload(port: int, pts: list[tuple[float, float]]) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.geofence import GeofenceAsync
    from mavsdk.plugins.geofence.geofence import FenceType, GeofenceData, Point, Polygon

    conf = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(conf) as sdk:
        await sdk.add_any_connection(f"tcpout://127.0.0.1:{port}")
        drone = await sdk.first_autopilot(timeout_s=10)
        if drone is None:
            raise SystemExit("MAVSDK found no autopilot")
        poly = Polygon([Point(la, lo) for la, lo in pts], FenceType.INCLUSION)
        await GeofenceAsync(drone).upload_geofence(GeofenceData([poly], []))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--at", type=int, default=60, help="upload after this many decisions")
    ap.add_argument("--speedup", type=float, default=100.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="area-bench")
    args = ap.parse_args(argv)
    import mavsdk

    mavsdk.log_subscribe(lambda level, msg, file, line: True)
    cfg = SitlConfig(scenario=args.scenario, steps=args.steps, speedup=args.speedup,
                     seed=args.seed, out_dir=args.out, gcs_udp="", compare_fastsim=False)
    t0 = time.monotonic()
    with SitlRun(cfg) as run:
        run.start()
        hub = run.hub
        assert hub is not None

        def ready(d: dict[int, int]) -> bool:
            return len(d) == run.n and all(v >= args.at for v in d.values())

        if not hub.progress.wait_for(ready, 3600):
            print("the agents did not reach", args.at, "decisions", file=sys.stderr)
            return 1
        print(f"[{time.monotonic() - t0:.0f} s] {args.at} decisions each: uploading the "
              "western half to vehicle 0 (MAVSDK)", flush=True)
        asyncio.run(asyncio.wait_for(upload(run.ports[0].gcs_tcp,
                                            west_half(run.scenario.area_frame())), 60))
        run.supervise(threading.Event())
        rep = run.finish()
    out = {
        "scenario": args.scenario, "steps": args.steps, "upload_after_decisions": args.at,
        "seed": args.seed, "speedup": args.speedup, "area": rep.get("area"),
        "max_cim_divergence": rep.get("max_cim_divergence"),
        "decision_to_setpoint_ms": rep.get("decision_to_setpoint_ms"),
        "host_cpu": rep.get("host_cpu"), "ended_by": rep.get("ended_by"),
        "coverage": rep.get("coverage"), "targets_found": rep.get("targets_found"),
        "wall_s": round(time.monotonic() - t0, 1),
    }
    Path(args.out, "area_bench.json").write_text(json.dumps(out, indent=2))
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
