"""The run's speedup as the launcher sets it: idle, probe and run phases (``Pacer``).

:class:`Pacer` drives :mod:`sitl_sim.launch.speedup`'s measurement on a live run. The
launcher calls :meth:`Pacer.begin_idle` once every child is up (the shared clock at the
start-up speedup), :meth:`Pacer.end_idle` after :data:`~sitl_sim.launch.speedup.IDLE_WALL_S`
(the clock then goes to the probe speedup, through ``set_speedup``),
:meth:`Pacer.begin_search` when the preflight is done, and :meth:`Pacer.poll` from its
supervision loop: once every agent has decided, each probe lasts
:func:`~sitl_sim.launch.speedup.probe_wall_s`; a probe that did not keep up is repeated at
half the speedup, one that did gives the estimate and the choice (verified by one more
probe when it is much faster), which either sets the run's speedup or raises
:class:`~sitl_sim.errors.SpeedupRefused`. :meth:`Pacer.end_search` measures the whole
search's CPU per sim second. In ``fixed`` mode only the search's start and end are
sampled. The CPU counters and the clock come in as callables, so the phases are tested
without processes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from sitl_sim.errors import SpeedupRefused
from sitl_sim.launch.speedup import (
    IDLE_WALL_S,
    MIN_SPEEDUP,
    PROBE_SPEEDUP,
    SATURATED_SHARE,
    Choice,
    CpuSample,
    Load,
    choose,
    estimate,
    kept_up,
    measure,
    nice_speedup,
    probe_wall_s,
)


@dataclass
class Pacer:
    """The speedup phases of one run.

    ``mode`` ``auto``/``check``/``fixed`` (:data:`~sitl_sim.launch.speedup.MODES`);
    ``ceiling`` the configured speedup (auto: the most; check: the one asked; fixed: the
    run's); ``step_s`` the decision step (sim s); ``sample()`` reads the children's CPU
    now; ``set_speedup(s)`` sets the shared clock's speedup (the world's file and SIGUSR1).

    Probes: the first at ``min(probe_speedup, ceiling)``; one that did not keep up is
    repeated at half the speedup. From one that kept up the model picks a speedup; if that
    is more than :data:`VERIFY_ABOVE` times the probe's, one more probe at it verifies it
    (kept up, and the children's cores under
    :data:`~sitl_sim.launch.speedup.SATURATED_SHARE` of the available): if it fails, the
    run goes on at the larger of the proven speedup and half the verified one.
    """

    mode: str
    ceiling: float
    n_uavs: int
    n_cores: int
    step_s: float
    sample: Callable[[], CpuSample]
    set_speedup: Callable[[float], None]
    probe_speedup: float = PROBE_SPEEDUP
    #: what the phases say as they go (the launcher's events)
    note: Callable[[str], None] = lambda _msg: None
    #: the speedup the clock runs at now (None: the start-up's)
    speedup: float | None = None
    choice: Choice | None = None
    idle: Load | None = None
    probes: list[Load] = field(default_factory=list)
    search: Load | None = None
    #: the fastest probe's speedup that kept up
    proven: float = 0.0
    #: (sim s, speedup) each time the launcher set the clock
    changes: list[tuple[float, float]] = field(default_factory=list)
    _a: CpuSample | None = None
    _search_start: CpuSample | None = None
    _probing: bool = False
    _verifying: bool = False
    _started: bool = False
    #: the probes that kept up (the model's points)
    _kept: list[Load] = field(default_factory=list)

    @property
    def measured(self) -> bool:
        return self.mode != "fixed"

    @property
    def idle_wall_s(self) -> float:
        """How long the launcher waits between :meth:`begin_idle` and :meth:`end_idle`."""
        return IDLE_WALL_S if self.measured else 0.0

    def _set(self, speedup: float, sim_s: float) -> None:
        self.speedup = speedup
        self.changes.append((round(sim_s, 3), speedup))
        self.set_speedup(speedup)

    def begin_idle(self) -> None:
        if self.measured:
            self._a = self.sample()

    def end_idle(self) -> None:
        """The idle load measured; the clock goes to the probe speedup (measured modes)."""
        if not self.measured:
            return
        b = self.sample()
        if self._a is not None:
            self.idle = measure(self._a, b, self.n_cores)
        self.probe_speedup = min(self.probe_speedup, self.ceiling)
        self._set(self.probe_speedup, b.sim_s)

    def begin_search(self) -> None:
        self._search_start = self._a = self.sample()
        self._probing = self.measured

    def _probe_at(self, speedup: float, sim_s: float) -> None:
        self._set(speedup, sim_s)
        self._a = self.sample()

    def poll(self, wall_s: float, decisions: int) -> Choice | None:
        """Called from the supervision loop at monotonic ``wall_s`` with the agents'
        ``decisions`` so far: the choice once it is made (then None again); raises
        :class:`SpeedupRefused` naming the speedup. The first probe starts once every agent
        has made its first decision (the search's start-up is no measure of its pace)."""
        if not self._probing or self._a is None or self.speedup is None:
            return None
        if not self._started:
            if decisions < self.n_uavs:
                return None
            self._started = True
            self._a = self.sample()
            return None
        if wall_s - self._a.wall_s < probe_wall_s(self.speedup, self.step_s):
            return None
        b = self.sample()
        load = measure(self._a, b, self.n_cores)
        self.probes.append(load)
        ok = kept_up(load, n_uavs=self.n_uavs, step_s=self.step_s)
        if self._verifying:
            return self._verified(load, ok, b.sim_s)
        if not ok:
            if self.speedup / 2.0 >= MIN_SPEEDUP:
                self.note(f"probe at speedup {self.speedup:g}: {load.decisions} decisions of "
                          f"{self.n_uavs * (load.sim_s / self.step_s - 1.0):.0f} due, "
                          f"{load.cores:.2f} cores used, {load.idle_cores:.2f} idle; probing "
                          f"at {self.speedup / 2.0:g}")
                self._probe_at(self.speedup / 2.0, b.sim_s)
                return None
            self._probing = False
            due = max(1.0, self.n_uavs * (load.sim_s / self.step_s - 1.0))
            need = nice_speedup(self.speedup * load.decisions / due)
            raise SpeedupRefused(
                f"speedup {self.speedup:g} cannot be carried with {self.n_uavs} UAVs: the "
                f"agents made {load.decisions} of the {due:.0f} decisions due at it (the "
                f"children used {load.cores:.2f} cores, {load.idle_cores:.2f} idle); it "
                f"would need speedup {need:g} or less, under the minimum {MIN_SPEEDUP:g}: "
                f"run fewer than {self.n_uavs} UAVs or on a quieter machine")
        self.proven = max(self.proven, self.speedup)
        self._kept.append(load)
        choice = self._choose(self._kept)
        assert choice.speedup is not None
        if choice.speedup > VERIFY_ABOVE * self.speedup:
            self.note(f"probe at speedup {self.speedup:g} kept up ({load.cores:.2f} cores, "
                      f"{load.idle_cores:.2f} idle): verifying speedup {choice.speedup:g}")
            self._verifying = True
            self._probe_at(choice.speedup, b.sim_s)
            self.choice = choice
            return None
        return self._settle(choice, b.sim_s)

    def _choose(self, probes: list[Load]) -> Choice:
        choice = choose(estimate(self.idle, probes, self.proven), self.mode, self.ceiling,
                        n_uavs=self.n_uavs)
        if choice.speedup is None:
            self._probing = False
            self.choice = choice
            raise SpeedupRefused(choice.how)
        return choice

    def _verified(self, load: Load, ok: bool, sim_s: float) -> Choice:
        assert self.choice is not None and self.speedup is not None
        capped = load.cores >= SATURATED_SHARE * load.available_cores
        if ok and not capped:
            self.proven = max(self.proven, self.speedup)
            return self._settle(self.choice, sim_s)
        back = max(self.proven, nice_speedup(self.speedup / 2.0))
        why = (f"the probe at {self.speedup:g} " + ("did not keep up" if not ok else
               f"used {load.cores:.2f} of {load.available_cores:.2f} cores"))
        if self.mode == "check":
            self._probing = False
            self.choice = Choice(None, self.mode, self.ceiling,
                                 f"speedup {self.ceiling:g} cannot be carried with "
                                 f"{self.n_uavs} UAVs: {why}; the most this machine carries "
                                 f"now is speedup {back:g}: run with --speedup {back:g} or "
                                 "without --speedup (the launcher picks)",
                                 self.choice.estimate)
            raise SpeedupRefused(self.choice.how)
        return self._settle(Choice(back, self.mode, self.ceiling,
                                   f"auto: speedup {back:g} ({why}; back to the larger of "
                                   f"the proven {self.proven:g} and half of it)",
                                   self.choice.estimate), sim_s)

    def _settle(self, choice: Choice, sim_s: float) -> Choice:
        assert choice.speedup is not None
        self._probing = self._verifying = False
        self.choice = choice
        if choice.speedup != self.speedup:
            self._set(choice.speedup, sim_s)
        return choice

    def end_search(self) -> None:
        if self._search_start is not None:
            self.search = measure(self._search_start, self.sample(), self.n_cores)

    def run_speedup(self) -> float:
        """The speedup the run's search ran at (the last one set; fixed: the configured)."""
        return self.ceiling if self.speedup is None else self.speedup

    def to_dict(self) -> dict[str, Any]:
        """The report's ``speedup_choice``: mode, the choice, the loads it came from and the
        search's CPU per sim second (``cpu_s_per_sim_s``, children and launcher)."""
        s = self.search
        return {
            "mode": self.mode, "requested": self.ceiling, "speedup": self.run_speedup(),
            "proven_speedup": self.proven,
            "choice": None if self.choice is None else self.choice.to_dict(),
            "idle": None if self.idle is None else self.idle.to_dict(),
            "probes": [p.to_dict() for p in self.probes],
            "changes": [list(c) for c in self.changes],
            "search": None if s is None else s.to_dict(),
            "cpu_s_per_sim_s": (round(s.cores / s.speedup, 5)
                                if s is not None and s.speedup > 0 else None),
            "steal_pct": None if s is None else s.steal_pct,
        }


#: a chosen speedup more than this many times the probe's is verified by one more probe
VERIFY_ABOVE = 1.5
