"""Zenoh fuzz: random and mutated payloads on every swarm key beside a running swarm.

A ``swarm sitl`` run of the ``small`` scenario; a fuzzer session on the launcher's router
publishes, for ``--seconds`` wall, random bytes, valid messages with a byte flipped, cut
short or with bytes added, and valid messages of a type the key does not carry, on every
key of every kind (every UAV's ``obs``, ``plan``, ``state``, ``digest``, ``area``,
``targets``, ``detect``, ``truth``, ``clock/hold``, and ``clock``,
``sim/targets``), and queries ``hist/*`` with bad parameters. Afterwards: did every process
live and the run finish with the maps agreeing, and how many rejections each process
counted, by reason, against the fuzz messages it subscribes to. Writes ``OUT/fuzz.json``.

    python benchmarks/zenoh_fuzz.py --seconds 60 --out /tmp/fuzz
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol.keys import KeySpace, Kind  # noqa: E402
from protocol.messages import (  # noqa: E402
    AgentState,
    ClockTick,
    MapDigest,
    PlanMsg,
    VehicleTruth,
    encode,
    plan_cells,
)
from protocol.zenoh_cfg import ZenohConfig, open_session  # noqa: E402
from sitl_sim.launch.config import SitlConfig  # noqa: E402
from sitl_sim.launch.run import SitlRun  # noqa: E402

KINDS = (Kind.OBS, Kind.PLAN, Kind.STATE, Kind.DIGEST, Kind.AREA, Kind.TARGETS, Kind.DETECT,
         Kind.TRUTH, Kind.CLOCK_HOLD)
#: what an agent subscribes to (its own keys are its echo, skipped uncounted)
AGENT_READS = {Kind.OBS, Kind.PLAN, Kind.STATE, Kind.DIGEST, Kind.AREA}
AGENT_OWN_READS = {Kind.DETECT}


def _samples() -> list[bytes]:
    """Valid messages of several types (the mutations' material)."""
    cells = plan_cells((3, 3, 2), [0, 1, -1])
    return [encode(m) for m in (
        PlanMsg(uav=0, step=5, start=(3, 3, 2), moves=[0, 1, -1], cells=cells),
        AgentState(uav=0, step=5, sim_time_us=1, lat_e7=0, lon_e7=0, alt_m=100.0, cell=(1, 1),
                   heading=0, status=1, armed=True, guided=True, flight_mode=15,
                   targets_confirmed=0, decisions=1, setpoints_sent=1, msgs_sent=1,
                   msgs_received=1, msgs_rejected=0, digest=bytes(16)),
        MapDigest(uav=0, step=10, digest=bytes(16)),
        ClockTick(seq=1, sim_time_us=1, speedup=1.0, lockstep=False, paused=False),
        VehicleTruth(uav=0, sim_time_us=1, lat_e7=0, lon_e7=0, alt_m=1.0, heading_deg=0.0,
                     course_deg=0.0, groundspeed_mps=0.0, armed=False, flight_mode=0),
    )]


def _payload(rng: np.random.Generator, samples: list[bytes], kind: Kind) -> tuple[str, bytes]:
    """A payload the key must refuse, and how it was made."""
    how = rng.integers(0, 5)
    if how == 0:
        return "random", rng.bytes(int(rng.integers(0, 300)))
    base = bytearray(samples[int(rng.integers(0, len(samples)))])
    if how == 1:
        i = int(rng.integers(0, len(base)))
        base[i] ^= 1 << int(rng.integers(0, 8))
        return "flipped", bytes(base)
    if how == 2:
        return "cut", bytes(base[: int(rng.integers(0, len(base)))])
    if how == 3:
        return "grown", bytes(base) + rng.bytes(int(rng.integers(1, 20)))
    # a valid message of another type than the key carries
    wrong = {Kind.PLAN: 1, Kind.STATE: 0, Kind.DIGEST: 0, Kind.TRUTH: 0}.get(kind, 0)
    return "wrong_type", samples[wrong]


def fuzz(session: zenoh.Session, keys: KeySpace, n: int, seconds: float, rate_hz: float,
         seed: int, stop: threading.Event) -> Counter[str]:
    rng = np.random.default_rng(seed)
    samples = _samples()
    sent: Counter[str] = Counter()
    targets = [(k, u) for k in KINDS for u in range(n)] + [(Kind.CLOCK, None),
                                                             (Kind.SIM_TARGETS, None)]
    pubs = {t: session.declare_publisher(keys.key(t[0], t[1]),
                                         congestion_control=zenoh.CongestionControl.BLOCK)
            for t in targets}
    t_end = time.monotonic() + seconds
    period = 1.0 / rate_hz
    nxt = time.monotonic()
    while time.monotonic() < t_end and not stop.is_set():
        kind, uav = targets[int(rng.integers(0, len(targets)))]
        how, data = _payload(rng, samples, kind)
        pubs[(kind, uav)].put(data)
        sent[f"{kind.value}/{'' if uav is None else uav}"] += 1
        sent[f"how:{how}"] += 1
        if rng.random() < 0.05:  # a history query with bad parameters
            session.get(f"{keys.wildcard(Kind.HIST)}?{rng.bytes(6).hex()}", lambda _r: None,
                        timeout=1.0)
            sent["hist_query"] += 1
        nxt += period
        stop.wait(max(0.0, nxt - time.monotonic()))
    for p in pubs.values():
        p.undeclare()
    return sent


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate-hz", type=float, default=100.0)
    ap.add_argument("--steps", type=int, default=0, help="decisions [enough for --seconds]")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="fuzz-out")
    args = ap.parse_args(argv)
    steps = args.steps or int(args.seconds * 100 / 25.0) + 40
    cfg = SitlConfig(scenario="small", steps=steps, speedup=100.0, out_dir=args.out,
                     gcs_udp="", compare_fastsim=False)
    stop = threading.Event()
    with SitlRun(cfg) as run:
        run.start()
        assert run.hub is not None
        ends: list[str] = []
        th = threading.Thread(target=lambda: ends.append(run.supervise(threading.Event())),
                              daemon=True)
        th.start()
        keys = KeySpace(cfg.mission)
        with open_session(ZenohConfig(mode="client", connect=(run.hub.endpoint,),
                                      multicast_scouting=False)) as zs:
            sent = fuzz(zs, keys, run.n, args.seconds, args.rate_hz, args.seed, stop)
        th.join(600)
        rep = run.finish()
    out = Path(args.out)
    per_agent: dict[str, Any] = {}
    for u in range(run.n):
        a = json.loads((out / f"agent{u}.json").read_text())
        expect = sum(v for k, v in sent.items() if "/" in k and not k.startswith("how")
                     and _agent_reads(k, u))
        per_agent[f"agent{u}"] = {"rejected": a["rejected"],
                                  "rejected_total": sum(a["rejected"].values()),
                                  "clock_rejected": a["clock"].get("rejected"),
                                  "fuzz_messages_it_reads": expect}
    world = json.loads((out / "world.json").read_text())
    res = {"seconds": args.seconds, "rate_hz": args.rate_hz, "sent": dict(sent),
           "ended_by": ends[:1], "crashes": rep.get("crashes"),
           "max_cim_divergence": rep.get("max_cim_divergence"),
           "agents": per_agent,
           "world": {"rejected": world.get("rejected"),
                     "clock_rejected": world.get("clock", {}).get("rejected")}}
    out.mkdir(parents=True, exist_ok=True)
    (out / "fuzz.json").write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))
    return 0 if not rep.get("crashes") and ends[:1] == ["agents finished"] else 1


def _agent_reads(key: str, uav: int) -> bool:
    kind, _, u = key.rpartition("/")
    if not u:
        return False
    k = Kind(kind)
    return (k in AGENT_READS and int(u) != uav) or (k in AGENT_OWN_READS and int(u) == uav)


if __name__ == "__main__":
    raise SystemExit(main())
