"""The speedup a run can carry: measured from the children's CPU, then chosen or refused.

A SITL swarm's CPU grows with the shared clock's speedup ``S``: the vehicles integrate and
stream, the agents decide and merge and the world senses once per sim second's worth of
work, while some of it (clock ticks, loops' wake-ups, the router) follows the wall clock.
The launcher models the CPU cores the run needs as ``cores(S) = base_cores +
cores_per_speedup * S`` and measures both terms on the run itself (:class:`CpuSample`,
:func:`measure`, :func:`estimate`):

* ``idle``: the processes up, at the start-up speedup (1), before the preflight;
* ``probe``: the first wall seconds of the search at a low speedup
  (:data:`PROBE_SPEEDUP`), the agents deciding with all their peers.

The cores available are the probe's own CPU plus the host's idle cores then (what steal
and other users leave; ``/proc/stat``). A probe *kept up* when the agents made at least
:data:`KEEP_UP_SHARE` of the decisions its sim time holds (:func:`kept_up`); one that did
not is repeated at half the speedup, and below :data:`MIN_SPEEDUP` the run is refused. A
speedup is *carried* when a probe at it (or faster) kept up, or when the model says it
needs at most :data:`CARRY_SHARE` of the cores available (:class:`Estimate`).
:func:`choose` picks, in ``auto`` mode, the largest :func:`nice_speedup` up to the ceiling
that is carried; in ``check`` mode it keeps the requested one if carried and otherwise
refuses, naming the largest it would carry. Pure except :func:`sample` (``/proc``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from sitl_sim.hostload import CpuTimes, cpu_share, group_cpu_s, read_cpu_times, self_cpu_s

#: a speedup is carried when the run needs at most this share of the cores available
CARRY_SHARE = 0.85
#: a probe kept up when the agents made at least this share of the decisions due
KEEP_UP_SHARE = 0.75
#: a probe whose children used this share of the cores available was capped (it may have
#: needed more)
SATURATED_SHARE = 0.95
#: the speedup the search starts at to be measured (at most the run's ceiling)
PROBE_SPEEDUP = 10.0
#: the wall seconds of the idle measurement and of each probe (at least
#: :data:`PROBE_MIN_STEPS` decision steps of sim time)
IDLE_WALL_S = 3.0
PROBE_WALL_S = 10.0
PROBE_MIN_STEPS = 4.0
#: below this the probe does not go (a run that cannot carry it is refused)
MIN_SPEEDUP = 1.0
#: the modes: ``auto`` picks, ``check`` keeps or refuses the requested, ``fixed`` runs it
MODES = ("auto", "check", "fixed")


@dataclass(frozen=True)
class CpuSample:
    """One reading: wall (monotonic) and shared-clock time, CPU seconds by child name (the
    launcher's own as ``launcher``), the agents' decisions so far (all agents) and the
    host's counters."""

    wall_s: float
    sim_s: float
    cpu_s: Mapping[str, float]
    host: CpuTimes | None
    decisions: int = 0


def sample(pgids: Mapping[str, int], sim_s: float, decisions: int = 0) -> CpuSample:
    """The CPU seconds so far of each child's process group (``name -> pgid``) and of this
    process, at shared-clock time ``sim_s`` with ``decisions`` made."""
    by_pgid = group_cpu_s(pgids.values())
    cpu = {name: by_pgid.get(g, 0.0) for name, g in pgids.items()}
    cpu["launcher"] = self_cpu_s()
    return CpuSample(time.monotonic(), float(sim_s), cpu, read_cpu_times(), int(decisions))


def role_of(name: str) -> str:
    """``vehicle3`` -> ``vehicle``, ``agent11`` -> ``agent``, ``world`` -> ``world``."""
    return name.rstrip("0123456789") or name


@dataclass(frozen=True)
class Load:
    """What the children used between two samples: ``cores`` (CPU s per wall s) by role
    and in all, the measured ``speedup`` (sim s per wall s), the host's ``idle_cores`` and
    ``steal_pct``, the agents' ``decisions`` and the ``sim_s`` it covered;
    ``available_cores`` = ``cores`` + ``idle_cores``."""

    wall_s: float
    speedup: float
    cores: float
    cores_by_role: Mapping[str, float]
    idle_cores: float
    steal_pct: float | None
    decisions: int = 0
    sim_s: float = 0.0

    @property
    def available_cores(self) -> float:
        return self.cores + self.idle_cores

    def to_dict(self) -> dict[str, Any]:
        return {"wall_s": round(self.wall_s, 2), "speedup": round(self.speedup, 2),
                "sim_s": round(self.sim_s, 1), "decisions": self.decisions,
                "cores": round(self.cores, 3),
                "cores_by_role": {k: round(v, 3) for k, v in sorted(self.cores_by_role.items())},
                "idle_cores": round(self.idle_cores, 3),
                "available_cores": round(self.available_cores, 3),
                "steal_pct": self.steal_pct}


def measure(a: CpuSample, b: CpuSample, n_cores: int) -> Load:
    """The load between samples ``a`` and ``b`` on a host of ``n_cores`` (children that
    exist in only one sample count from 0)."""
    wall = max(b.wall_s - a.wall_s, 1e-9)
    by_role: dict[str, float] = {}
    for name, t in b.cpu_s.items():
        d = max(0.0, t - a.cpu_s.get(name, 0.0))
        r = role_of(name)
        by_role[r] = by_role.get(r, 0.0) + d / wall
    share = cpu_share(a.host, b.host)
    idle = n_cores * share["idle_pct"] / 100.0 if share else max(0.0, n_cores - sum(
        by_role.values()))
    return Load(wall, (b.sim_s - a.sim_s) / wall, sum(by_role.values()), by_role, idle,
                share["steal_pct"] if share else None, max(0, b.decisions - a.decisions),
                b.sim_s - a.sim_s)


def probe_wall_s(speedup: float, step_s: float) -> float:
    """How long a probe at ``speedup`` lasts (wall s): :data:`PROBE_WALL_S`, or long enough
    for :data:`PROBE_MIN_STEPS` decision steps of sim time."""
    return max(PROBE_WALL_S, PROBE_MIN_STEPS * step_s / max(speedup, 1e-9))


def kept_up(load: Load, *, n_uavs: int, step_s: float) -> bool:
    """The agents made at least :data:`KEEP_UP_SHARE` of the decisions the probe's sim time
    holds (one per agent per ``step_s``, less one each for the step under way)."""
    due = n_uavs * (load.sim_s / step_s - 1.0)
    return load.decisions >= KEEP_UP_SHARE * due


@dataclass(frozen=True)
class Estimate:
    """``cores(S) = base_cores + cores_per_speedup * S``, the cores available and the
    fastest speedup a probe ran at and kept up (``proven``, 0: none)."""

    base_cores: float
    cores_per_speedup: float
    available_cores: float
    proven: float = 0.0

    def cores_at(self, speedup: float) -> float:
        return self.base_cores + self.cores_per_speedup * speedup

    def modelled(self) -> float:
        """The largest speedup the model carries (needing :data:`CARRY_SHARE` of the
        cores), 0 when not even the wall-clock part fits."""
        room = CARRY_SHARE * self.available_cores - self.base_cores
        if room <= 0:
            return 0.0
        if self.cores_per_speedup <= 0:
            return math.inf
        return room / self.cores_per_speedup

    def most(self) -> float:
        """The largest speedup carried: a proven one, or the model's."""
        return max(self.proven, self.modelled())

    def carried(self, speedup: float) -> bool:
        return speedup <= self.most() + 1e-9

    def to_dict(self) -> dict[str, Any]:
        most = self.most()
        return {"base_cores": round(self.base_cores, 4),
                "cores_per_speedup": round(self.cores_per_speedup, 5),
                "available_cores": round(self.available_cores, 3),
                "carry_share": CARRY_SHARE, "proven_speedup": self.proven,
                "most_carried": None if math.isinf(most) else round(most, 2)}


def estimate(idle: Load | None, probes: Sequence[Load], proven: float = 0.0) -> Estimate:
    """The model from the idle load and the probes (the last one's cores available):
    the least-squares line through their ``(speedup, cores)`` points, slope and intercept
    at least 0; with one point every core of it is taken to follow the clock (an
    over-estimate: a lower speedup is chosen)."""
    pts = [(p.speedup, p.cores) for p in ([idle] if idle is not None else []) + list(probes)]
    last = probes[-1]
    xs = [x for x, _ in pts]
    if len(pts) < 2 or max(xs) - min(xs) < 1e-6:
        return Estimate(0.0, last.cores / max(last.speedup, 1e-9), last.available_cores, proven)
    mx = sum(xs) / len(pts)
    my = sum(y for _, y in pts) / len(pts)
    b = max(0.0, sum((x - mx) * (y - my) for x, y in pts) / sum((x - mx) ** 2 for x in xs))
    a = max(0.0, my - b * mx)
    return Estimate(a, b, last.available_cores, proven)


def nice_speedup(x: float) -> float:
    """``x`` rounded down to a round figure: a multiple of 5 from 10 up, a whole number
    from 1, tenths below (0 for less than 0.1)."""
    if not x > 0:
        return 0.0
    if math.isinf(x):
        return x
    if x >= 10.0:
        return float(5 * math.floor(x / 5.0 + 1e-9))
    if x >= 1.0:
        return float(math.floor(x + 1e-9))
    return math.floor(10.0 * x + 1e-9) / 10.0


@dataclass(frozen=True)
class Choice:
    """The speedup chosen (None: refused), how, and the figures it came from."""

    speedup: float | None
    mode: str
    requested: float
    how: str
    estimate: Estimate | None = None

    @property
    def refused(self) -> bool:
        return self.speedup is None

    def to_dict(self) -> dict[str, Any]:
        return {"speedup": self.speedup, "mode": self.mode, "requested": self.requested,
                "how": self.how,
                "estimate": None if self.estimate is None else self.estimate.to_dict()}


def choose(est: Estimate, mode: str, requested: float, *, n_uavs: int) -> Choice:
    """The run's speedup from the estimate: ``auto``: the largest :func:`nice_speedup` of
    what is carried, at most ``requested`` (the ceiling); ``check``: ``requested`` when it
    is carried, else refused naming the speedup that would be."""
    most = est.most()
    fit = min(requested, nice_speedup(most)) if most >= MIN_SPEEDUP else nice_speedup(most)
    figures = (f"{est.cores_per_speedup:.4f} CPU s per sim s + {est.base_cores:.2f} cores "
               f"at any speed, {est.available_cores:.2f} cores available; a probe kept up "
               f"at {est.proven:g}")
    if mode == "check":
        if est.carried(requested):
            return Choice(requested, mode, requested, f"speedup {requested:g} is carried: it "
                          f"needs {est.cores_at(requested):.2f} cores ({figures})", est)
        return Choice(None, mode, requested, _refusal(requested, est, fit, n_uavs, figures),
                      est)
    if fit < MIN_SPEEDUP:
        return Choice(None, mode, requested, _refusal(MIN_SPEEDUP, est, fit, n_uavs,
                                                      figures), est)
    why = "the ceiling" if fit >= requested else "the most carried"
    return Choice(fit, mode, requested, f"auto: speedup {fit:g} ({why}; the model says "
                  f"{est.cores_at(fit):.2f} cores; {figures})", est)


def _refusal(speedup: float, est: Estimate, fit: float, n_uavs: int, figures: str) -> str:
    alt = (f"run with --speedup {fit:g} or without --speedup (the launcher picks)"
           if fit >= MIN_SPEEDUP else f"run fewer than {n_uavs} UAVs or on a quieter machine")
    return (f"speedup {speedup:g} cannot be carried with {n_uavs} UAVs: it needs "
            f"{est.cores_at(speedup):.2f} cores of the {est.available_cores:.2f} available "
            f"({CARRY_SHARE:.0%}: {CARRY_SHARE * est.available_cores:.2f}; {figures}); the "
            f"most this machine carries now is speedup {fit:g}: {alt}")
