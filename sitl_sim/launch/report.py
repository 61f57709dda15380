"""``report.json`` from the children's output files: scores, divergence, latencies, exits.

:func:`build_report` reads ``world.json``, ``agent<I>.json`` and ``agent<I>_cim.npz`` from the
run's directory; :func:`max_cim_divergence` compares the agents' finalized maps at their
greatest common checkpoint; :func:`score_at` and :func:`leg_times_s` read the world's
curves and visits. Missing files are reported as such (None figures), never invented.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from autonomy.core.stats import percentiles
from protocol.jsonfile import read_json
from protocol.mission import decision_step
from sitl_sim.errors import SitlError
from sitl_sim.launch.supervisor import ChildExit
from sitl_sim.truth.claims import score_claims

# ----------------------------------------------------------------------------- report


@dataclass(frozen=True)
class Divergence:
    """Largest |p_i - p_j| between agents' finalized maps at their greatest common step."""

    value: float | None  # None when fewer than two agents have a common checkpoint
    step: int | None
    agents: tuple[int, ...]
    worst_pair: tuple[int, int] | None = None
    steps_by_agent: dict[int, list[int]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "value": self.value,
            "step": self.step,
            "agents": list(self.agents),
            "worst_pair": list(self.worst_pair) if self.worst_pair else None,
        }


def load_checkpoints(path: str | Path) -> dict[int, np.ndarray]:
    """``agent<I>_cim.npz`` -> ``{step: p (nx, ny)}``.

    Accepted layouts: arrays ``steps`` (K,) and ``p`` (K, nx, ny); or one array per
    checkpoint named ``p_<step>`` (or ``step_<step>``).
    """
    with np.load(Path(path)) as z:
        names = set(z.files)
        if "steps" in names and "p" in names:
            steps = np.asarray(z["steps"]).astype(np.int64).ravel()
            p = np.asarray(z["p"], dtype=np.float64)
            if p.ndim == 2:
                p = p[None]
            if p.shape[0] != steps.size:
                raise SitlError(f"{path}: {steps.size} steps but {p.shape[0]} maps")
            return {int(s): p[i] for i, s in enumerate(steps)}
        out: dict[int, np.ndarray] = {}
        for n in names:
            for pre in ("p_", "step_"):
                if n.startswith(pre) and n[len(pre):].isdigit():
                    out[int(n[len(pre):])] = np.asarray(z[n], dtype=np.float64)
        if not out:
            raise SitlError(f"{path}: no checkpoints (arrays {sorted(names)})")
        return out


def max_cim_divergence(maps: Mapping[int, Mapping[int, np.ndarray]]) -> Divergence:
    """``maps``: agent -> {step: p}. Compares every pair at the greatest step all have."""
    agents = tuple(sorted(a for a, m in maps.items() if m))
    steps_by = {a: sorted(maps[a]) for a in agents}
    if len(agents) < 2:
        return Divergence(None, None, agents, None, steps_by)
    common = set.intersection(*(set(maps[a]) for a in agents))
    if not common:
        return Divergence(None, None, agents, None, steps_by)
    k = max(common)
    worst = -1.0
    pair: tuple[int, int] | None = None
    for i, a in enumerate(agents):
        for b in agents[i + 1:]:
            pa, pb = maps[a][k], maps[b][k]
            if pa.shape != pb.shape:
                raise SitlError(f"agents {a} and {b} have maps of shapes {pa.shape}, {pb.shape}")
            d = float(np.max(np.abs(pa - pb)))
            if d > worst:
                worst, pair = d, (a, b)
    return Divergence(worst, int(k), agents, pair, steps_by)


# ----------------------------------------------------------------------------- report


#: a gap between two readings of this many steps or more spans a near-miss decision (the
#: world takes no reading on a pass), not one leg
LEG_GAP_STEPS = 1.8


def leg_times_s(world: Mapping[str, Any], uav: int) -> np.ndarray:
    """Sim seconds between UAV ``uav``'s consecutive readings in ``world.json``, shape (L,):
    from the first leg flown at altitude (the leg to the entry reading is the climb),
    without the gaps that span a near-miss decision (``LEG_GAP_STEPS``). With leg pacing
    each is about one ``step_s``."""
    visits = world["trajectories"][str(uav)]["visits_t_step_ix_iy_ndet"]
    legs = np.diff(np.array([v[0] for v in visits], dtype=np.float64)[1:])
    return legs[legs < LEG_GAP_STEPS * float(world["step_s"])]


def score_at(world: Mapping[str, Any], sim_s: float | None) -> dict[str, Any] | None:
    """``targets_found`` and ``coverage`` from the world's per-step curves at the step of
    sim time ``sim_s`` (the end of the search: the last agent's last decision), so that
    what the vehicles see while the agents drain (loitering over their last cell) does not
    count. None when the world wrote no curves or ``sim_s`` is None."""
    c = world.get("curves") or {}
    steps, found, cov = c.get("step") or [], c.get("targets_found") or [], c.get("coverage") or []
    if sim_s is None or not steps or not (len(steps) == len(found) == len(cov)):
        return None
    step_s = float(world.get("step_s") or 0.0)
    if not step_s > 0:
        return None
    k = decision_step(float(sim_s), step_s)
    i = next((j for j, s in enumerate(steps) if int(s) >= k), len(steps) - 1)
    return {"step": int(steps[i]), "sim_s": float(sim_s), "targets_found": int(found[i]),
            "coverage": float(cov[i])}


def build_report(
    out_dir: str | Path,
    *,
    n_uavs: int,
    exits: Sequence[ChildExit],
    wall_s: float,
    ended_by: str,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """``report.json`` from the children's files in ``out_dir`` (see module docstring).

    Missing files are reported as such (``None`` figures), never invented.
    """
    out = Path(out_dir)
    world = read_json(out / "world.json")
    extra = dict(extra or {})
    search_end = score_at(world, extra.get("search_end_sim_s")) if world else None
    by_name = {e.name: e for e in exits}
    agents: list[dict[str, Any]] = []
    lat: list[float] = []
    maps: dict[int, dict[int, np.ndarray]] = {}
    problems: list[str] = []
    for i in range(n_uavs):
        a = read_json(out / f"agent{i}.json")
        ex = by_name.get(f"agent{i}")
        entry: dict[str, Any] = {"uav": i, "exit": ex.to_dict() if ex else None,
                                 "report_file": a is not None}
        if a is None:
            problems.append(f"agent{i}.json missing")
        else:
            d2s = a.get("decision_to_setpoint_ms") or {}
            lat.extend(float(x) for x in d2s.get("samples", []))
            entry.update({
                "decisions": a.get("decisions"),
                "setpoints": a.get("setpoints"),
                "messages_sent": a.get("messages_sent"),
                "messages_received": a.get("messages_received"),
                "messages_rejected": a.get("messages_rejected"),
                "rejected": a.get("rejected"),
                "late_observations": a.get("late_observations"),
                "finalized_step": a.get("finalized_step"),
                "decision_to_setpoint_ms": {k: d2s.get(k) for k in ("p50", "p99", "max", "n")},
                "sim_s": a.get("sim_s"),
                # leg pacing (agent.process), near-miss decisions (agent.trigger), the
                # commands' ACKs (agent.acks)
                **{k: (a.get("counters") or {}).get(k, 0)
                   for k in ("speed_commands", "speed_refused", "pass_reached",
                             "commands_refused", "ack_retries", "ack_lost", "pauses",
                             "resumes", "streams_asked", "streams_refused",
                             "streams_unanswered")},
                **cells_entered(a.get("decision_log") or [],
                                float((world or {}).get("step_s") or 0.0)),
            })
        npz = out / f"agent{i}_cim.npz"
        if npz.exists():
            try:
                maps[i] = load_checkpoints(npz)
            except (SitlError, OSError, ValueError) as exc:
                problems.append(f"{npz.name}: {exc}")
        else:
            problems.append(f"{npz.name} missing")
        agents.append(entry)
    div = max_cim_divergence(maps)
    claims = swarm_claims(out, world, n_uavs)
    crashes = [e.to_dict() for e in exits if e.crashed]
    decisions = [a["decisions"] for a in agents if isinstance(a.get("decisions"), int)]
    final = {"targets_found": world.get("targets_found") if world else None,
             "coverage": world.get("coverage") if world else None}
    scored = search_end or final
    rep: dict[str, Any] = {
        "ended_by": ended_by,
        # at the end of the search (the last agent's last decision) when known, else the
        # world's final figures; both are kept
        "targets_found": scored["targets_found"],
        "n_targets": world.get("n_targets") if world else None,
        "coverage": scored["coverage"],
        "score_at": search_end,
        "world_final": final,
        "steps": max(decisions) if decisions else None,
        "steps_min": min(decisions) if decisions else None,
        "world_steps": world.get("steps") if world else None,
        "sim_s": world.get("sim_s") if world else None,
        "wall_s": round(float(wall_s), 3),
        "max_cim_divergence": div.value,
        "cim_divergence": div.to_dict(),
        "min_separation_m": world.get("min_separation_m") if world else None,
        "min_separation_pair": world.get("min_separation_pair") if world else None,
        "separation_alarm_m": world.get("separation_alarm_m") if world else None,
        "separation_violations": world.get("separation_violations") if world else None,
        "decision_to_setpoint_ms": percentiles(lat),
        "claims": claims,
        "agents": agents,
        "crashes": crashes,
        "children": [e.to_dict() for e in exits],
        "clock_hold_timeouts": ((world.get("clock") or {}).get("hold_timeouts")
                                if world else None),
        "world_rejected": world.get("rejected_total") if world else None,
        "world_readings": world.get("readings") if world else None,
        "problems": problems if world else ["world.json missing", *problems],
    }
    if extra:
        rep.update(extra)
    return rep


#: a leg "within the step" takes at most this many steps (turns add a few per cent)
LEG_STEPS_MAX = 1.25


def cells_entered(log: Sequence[Sequence[float]], step_s: float) -> dict[str, Any]:
    """How the decisions' target cells were reached, from an agent's ``decision_log``
    (``[step, sim_s, ix, iy, entered]`` per decision, in order): ``cells_entered_frac`` is
    the share of targets (every decision after the first reached the previous one's) that
    the vehicle entered (a position in the acceptance radius, or the world's reading of it)
    at most :data:`LEG_STEPS_MAX` steps after the decision that chose it; ``leg_steps`` the
    legs' durations in steps (p50, max)."""
    if len(log) < 2 or step_s <= 0:
        return {"cells_entered_frac": None, "leg_steps": None}
    legs = np.diff(np.asarray([float(d[1]) for d in log])) / step_s
    entered = np.asarray([bool(d[4]) for d in log[1:]])
    ok = entered & (legs <= LEG_STEPS_MAX)
    return {"cells_entered_frac": round(float(ok.mean()), 4),
            "leg_steps": {"p50": round(float(np.median(legs)), 3),
                          "max": round(float(legs.max()), 3)}}


def swarm_claims(out: Path, world: Mapping[str, Any] | None,
                 n_uavs: int) -> dict[str, Any] | None:
    """The swarm's confirmed targets (agent 0's list; every agent's ``same_as_agent0``)
    scored against the world's target tracks (:func:`sitl_sim.truth.claims.score_claims`);
    None without the files."""
    lists = []
    estimates: list[Any] = []
    for i in range(n_uavs):
        a = read_json(out / f"agent{i}.json")
        lists.append(None if a is None else [(int(c["step"]), int(c["ix"]), int(c["iy"]))
                                             for c in a.get("targets_confirmed") or []])
        if i == 0 and a is not None:
            estimates = a.get("targets") or []
    tracks = (world or {}).get("target_tracks") or {}
    sc = (world or {}).get("scenario") or {}
    if lists[0] is None or not tracks.get("xy_m") or "cell_m" not in sc:
        return None
    s = score_claims(lists[0], np.asarray(tracks["xy_m"], dtype=np.float64),
                     np.asarray(world.get("found_step") or [], dtype=np.int64),  # type: ignore[union-attr]
                     float(sc["cell_m"]))
    s["same_as_agent0"] = [c == lists[0] for c in lists]
    # agent 0's confirmed targets as last estimated (id, lat/lon, sigma, ...)
    s["targets"] = estimates
    return s

