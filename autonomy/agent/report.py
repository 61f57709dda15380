"""The agent's result files: ``agent<I>.json`` (counters, latencies) and ``agent<I>_cim.npz``.

:func:`agent_report` builds the JSON object the launcher's report and the tests read (its
``counters`` are :meth:`autonomy.agent.counters.AgentCounters.as_dict`, its ``rejected``
the rejections per reason); :func:`write_outputs` writes both files into ``--out DIR``
(the JSON atomically, :func:`protocol.jsonfile.write_json`). The ``.npz`` holds ``steps``
(K,) and ``p`` (K, nx, ny): the finalized map checkpoints.

**Latency** (``decision_to_setpoint_ms`` in the report): wall time (monotonic) from the
moment the agent has what it needs to decide -- the later of the receipt of the
position message that reached the acceptance radius and the arrival (Zenoh callback)
of its own observation of that cell, or the expiry of the bounded wait (from the first
of the two) when the second did not come -- to the setpoint written to the socket.
The wait itself is reported separately (``obs_wait_ms``: from the first input to
"ready"), as is the core's share (``decide_ms``, and its thread CPU time
``decide_cpu_ms``: where the two differ the process was waiting for a core). The
decision is taken in the loop pass in which the second input arrives (both wake the
loop's ``select``; no polling), and between decisions the loop precomputes the map
replay to the current step, and to the next one once every alive UAV's observation of
this step is in (:meth:`autonomy.agent.core.AgentCore.prepare`), so a decision only
folds its own step, plans, and finds the peers whose planned legs pass near its next two.
The collector runs right after decisions (:mod:`autonomy.agent.gc_policy`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from autonomy.agent.config import AgentConfig
from autonomy.agent.counters import AgentCounters
from autonomy.core.confirmed import TargetEstimate
from autonomy.core.merge import Checkpoint, MergedCIM
from autonomy.core.stats import percentiles
from protocol.config import to_dict
from protocol.geodesy import AreaFrame
from protocol.jsonfile import write_json
from protocol.search import SearchConfig


@dataclass
class Latencies:
    """The agent's measured samples (ms, wall); see :mod:`autonomy.agent.process`."""

    #: from "ready" (both inputs in, or the wait over) to the setpoint written
    decision_to_setpoint_ms: list[float] = field(default_factory=list)
    #: from the first input of a decision to "ready"
    obs_wait_ms: list[float] = field(default_factory=list)
    #: the core's decision, wall time ...
    decide_ms: list[float] = field(default_factory=list)
    #: ... and its thread CPU time (wall >> CPU: the process waited for a core)
    decide_cpu_ms: list[float] = field(default_factory=list)


def agent_report(*, uav: int, sysid: int, seed: int, scenario: str, wall_s: float,
                 cpu_s: float,
                 sim_s: float, merge: MergedCIM, counters: AgentCounters,
                 latencies: Latencies, gc_gen2_ms: Sequence[float],
                 clock: dict[str, Any], done: bool, cfg: AgentConfig,
                 search: SearchConfig, frame: AreaFrame) -> dict[str, Any]:
    """The content of ``agent<I>.json`` (``frame`` places the confirmed targets)."""
    m = merge
    lat = latencies
    return {
        "uav": uav,
        "sysid": sysid,
        "seed": seed,
        "scenario": scenario,
        "wall_s": wall_s,
        # the process's CPU time (all threads), seconds
        "cpu_s": cpu_s,
        "sim_s": sim_s,
        "finalized_step": m.finalized_step,
        "decisions": counters.loop.decisions,
        "setpoints": counters.action.setpoints,
        "messages_sent": counters.bus.msgs_sent,
        "messages_received": counters.bus.msgs_received,
        "messages_rejected": counters.rejected.total,
        "rejected": counters.rejected.as_dict(),
        "merge": {
            "accepted": m.counters.accepted,
            "duplicates": m.counters.duplicates,
            "conflicts": m.counters.conflicts,
            "late": m.counters.late,
            # precomputed replays used by a decision or a finalization / computed anew
            "replay_hits": m.chain_hits,
            "replay_misses": m.chain_misses,
            "rejected": {k: v for k, v in m.counters.rejected.items() if v},
            # re-finalizations (autonomy.core.repair) and the looks they folded
            "repairs": m.repairer.repairs,
            "repaired_looks": m.repairer.repaired_looks,
            "late_pending": m.repairer.late_pending,
            "late_dropped": m.repairer.late_dropped,
            "archive_looks": len(m.repairer.archive),
        },
        "late_observations": m.counters.late,
        # the confirmations as made (the finalized map's events, in order) ...
        "targets_confirmed": [
            {"id": c.id, "step": c.step, "ix": c.ix, "iy": c.iy, "p": c.p, "uavs": list(c.uavs)}
            for c in m.confirmations
        ],
        # ... and the confirmed targets as now believed (re-estimated from later looks)
        "targets": confirmed_targets(m.finalized.confirmed(), frame, m.step_s),
        "counters": counters.as_dict(),
        "decision_to_setpoint_ms": {**percentiles(lat.decision_to_setpoint_ms),
                                    "samples": [round(x, 3) for x in
                                                lat.decision_to_setpoint_ms]},
        "decide_ms": percentiles(lat.decide_ms),
        # wall >> CPU: the process waited for a core (the machine is oversubscribed)
        "decide_cpu_ms": percentiles(lat.decide_cpu_ms),
        "gc_gen2_ms": percentiles(gc_gen2_ms),
        "obs_wait_ms": percentiles(lat.obs_wait_ms),
        "clock": clock,
        "done": done,
        "checkpoints": [{"step": c.step, "digest": c.wire_digest.hex()}
                        for c in m.checkpoints],
        "agent_config": to_dict(cfg),
        "search_config": to_dict(search),
    }


def confirmed_targets(estimates: Sequence[TargetEstimate], frame: AreaFrame,
                      step_s: float) -> list[dict[str, Any]]:
    """The confirmed targets for the report: id, WGS-84 position, area metres, 1-sigma,
    when confirmed and last seen (step and mission seconds), posterior, UAVs."""
    out = []
    for t in estimates:
        lat, lon, _ = frame.ned_to_latlon(t.y_m, t.x_m)
        out.append({
            "id": t.id, "lat_deg": round(float(lat), 7), "lon_deg": round(float(lon), 7),
            "x_m": round(t.x_m, 1), "y_m": round(t.y_m, 1), "sigma_m": round(t.sigma_m, 1),
            "confirmed_step": t.confirmed_step, "confirmed_s": t.confirmed_step * step_s,
            "last_seen_step": t.last_seen_step, "p": t.p, "uavs": list(t.uavs),
            "sightings": t.sightings,
        })
    return out


def write_outputs(out_dir: Path, uav: int, report: dict[str, Any],
                  checkpoints: Sequence[Checkpoint], shape: tuple[int, int]) -> None:
    """Write ``agent<uav>_cim.npz`` and ``agent<uav>.json`` into ``out_dir`` (created);
    raises ``OSError``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    cps = list(checkpoints)
    nx, ny = shape
    np.savez_compressed(
        out_dir / f"agent{uav}_cim.npz",
        steps=np.array([c.step for c in cps], dtype=np.int64),
        p=np.stack([c.p for c in cps]) if cps else np.zeros((0, nx, ny)),
    )
    write_json(out_dir / f"agent{uav}.json", report)
