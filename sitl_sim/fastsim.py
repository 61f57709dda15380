"""One whole search, in-process and deterministic from a seed, for any method.

No processes, no network, no clock: the loop below *is* the time. Per decision step
``k = 0 .. steps-1``:

1. every UAV senses the footprint of the cell it is in (:class:`~sitl_sim.truth.sensor.Sensor`)
   and the readings are scored (:class:`~sitl_sim.truth.score.Score`: a target counts once,
   at its first true detection; coverage counts each cell once);
2. the readings are folded into the team's CIM (``cim.observe``, stamped ``cim.step == k``)
   and, for a method that reads it, the planner's map ``cim.p`` derived (outside the
   decisions' timing);
3. every UAV plans from its state, given its peers' plans broadcast at step ``k-1``
   and shifted by one step (``PeerTable(plans, shift=1)``: as ``Plan.shifted()``) --
   Jacobi-style, as real distributed agents that plan at the same time would; the
   planner time of each decision is
   measured with ``time.perf_counter`` (a measurement, not simulation time);
4. each UAV executes its plan's first move;
5. ``cim.advance()`` (pheromones, prediction, ``step += 1``) and the targets move ``step_s``.

One team CIM stands in for the per-UAV CIMs: under the paper's hypothesis (2) of
lossless, delay-free communication every UAV folds the same observations in the same
order, so all per-UAV maps are identical to this one.

Before step 0 the world is set up as §3.3.1 describes: targets are drawn at ``t0``,
the intelligence report is taken at ``t0`` (position + Gaussian error), and the
targets keep moving for ``report_age_s`` before the UAVs enter from the bottom edge
(:func:`protocol.mission.entry_cells`, heading north; in a search area, inside it:
:func:`autonomy.core.area.entry_states`).

Randomness: ``SeedSequence(seed).spawn(3)`` gives independent streams for the
targets (placement and motion), the report and the sensor, so every method sees the
same targets, report and target motion for the same seed.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from autonomy.core.area import entry_states
from autonomy.core.baselines import make_method
from autonomy.core.cim import CIM
from autonomy.core.confirmed import Confirmation
from autonomy.core.observations import Observations
from autonomy.core.planner import PeerTable, Plan, UavState
from protocol.mission import ScenarioConfig, entry_cells
from protocol.search import SearchConfig
from sitl_sim.truth.draw import make_world
from sitl_sim.truth.score import Score
from sitl_sim.truth.sensor import Sensor


@dataclass(frozen=True)
class RunResult:
    """Everything one run produced (all arrays numpy; picklable for process pools).

    ``targets_found`` (steps,): distinct targets truly detected up to and including step k.
    ``coverage`` (steps,): fraction of all cells observed at least once up to step k.
    ``decision_s`` (steps * n_uavs,): planner wall time of each UAV decision, seconds.
    ``trajectories`` (n_uavs, steps + 1, 2): each UAV's cell before each step and at the end.
    ``headings`` (n_uavs, steps + 1): matching headings.
    ``target_tracks_m`` (steps + 1, n_targets, 2): target positions at each step, metres.
    ``report_xy_m`` (n_targets, 2): the intelligence report at t0.
    ``found_step`` (n_targets,): first step each target was truly detected, -1 if never.
    ``final_p`` (nx, ny): the team CIM's probability map after the last step.
    ``confirmations``: the CIM's confirmed detections, in order (scored against the truth
    by :func:`sitl_sim.truth.claims.score_claims`, with ``cell_m``).
    """

    method: str
    seed: int
    targets_found: NDArray[np.int64]
    coverage: NDArray[np.float64]
    decision_s: NDArray[np.float64]
    trajectories: NDArray[np.int64]
    headings: NDArray[np.int64]
    target_tracks_m: NDArray[np.float64]
    report_xy_m: NDArray[np.float64]
    found_step: NDArray[np.int64]
    final_p: NDArray[np.float64]
    confirmations: list[Confirmation] = field(default_factory=list)
    wall_s: float = 0.0
    #: (steps * n_uavs,) the planner's CPU time (this thread's) of each decision, seconds
    decision_cpu_s: NDArray[np.float64] | None = None
    cell_m: float = float("nan")  # the scenario's cell size (for scoring the claims)
    #: the search area's cells (None: the whole grid; coverage is then of the area's cells)
    area_cells: int | None = None
    #: looks at cells outside the search area (0 when the search keeps to it)
    looks_outside_area: int = 0


def run(
    method: str,
    scenario: ScenarioConfig,
    search: SearchConfig,
    seed: int,
    *,
    horizon: int | None = None,
    sensor_stream: int | None = None,
    area: NDArray[np.bool_] | None = None,
    on_step: Callable[[int, Mapping[int, Plan], Observations], None] | None = None,
) -> RunResult:
    """Run one search with ``method`` (see :data:`autonomy.core.baselines.METHODS`).

    ``search`` is used as given (build it with
    :func:`protocol.mission.resolve_search` to tie its sensor model to the scenario's).
    ``horizon`` overrides the planner horizon (not greedy's). ``sensor_stream`` draws
    another sensor-noise stream over the same world (targets, report and motion stay
    the seed's): the sensor's rng becomes ``default_rng([seed, sensor_stream])``.
    ``area`` (nx, ny) bool: the search area (None: the whole grid). The UAVs enter inside
    it (:func:`autonomy.core.area.entry_states`), the map keeps to it from step 0
    (:meth:`~autonomy.core.cim.CIM.apply_area`), the method is reset with it, and coverage
    is of its cells; looks outside it are counted in ``looks_outside_area``.
    ``on_step(k, plans, looks)``, if given, is called after the decisions of each step ``k``
    with every UAV's new plan and the step's looks (what the agents would publish: e.g. to
    size the messages).
    """
    t_wall = time.perf_counter()
    shape = scenario.shape
    n_u, n_t, steps = scenario.n_uavs, scenario.n_targets, scenario.steps
    m = make_method(method, search, horizon=horizon)
    targets, report, rng_t, rng_s = make_world(scenario, seed)
    if sensor_stream is not None:
        rng_s = np.random.default_rng([int(seed), int(sensor_stream)])
    rep = (shape, scenario.cell_m, report, scenario.report_sigma_m, scenario.report_age_s)
    spreads = m.spreads(*rep)
    # the targets belief starts from the spreads alone (the prior map would be unused)
    prior = m.prior(*rep) if spreads is None else None
    cim = CIM(shape, m.cfg, cell_m=scenario.cell_m, step_s=scenario.step_s,
              prior_p=prior, spreads=spreads)
    sensor = Sensor(shape, scenario.p_d, scenario.p_f, scenario.footprint_radius_cells)

    if area is None:
        states = [UavState(int(c[0]), int(c[1]), 0) for c in entry_cells(scenario)]
    else:
        area = np.asarray(area, dtype=bool)
        cim.apply_area(area)
        states = [UavState(*s) for s in entry_states(shape, n_u, area)]
    m.reset(shape, states, steps, area)

    traj = np.zeros((n_u, steps + 1, 2), dtype=np.int64)
    head = np.zeros((n_u, steps + 1), dtype=np.int64)
    tracks = np.zeros((steps + 1, n_t, 2), dtype=np.float64)
    decision_s = np.zeros(steps * n_u, dtype=np.float64)
    decision_cpu_s = np.zeros(steps * n_u, dtype=np.float64)
    score = Score(shape, n_t, area)
    confirmations: list[Confirmation] = []
    plans: dict[int, Plan] = {}
    uav_cells = np.zeros((n_u, 2), dtype=np.int64)

    for k in range(steps):
        for i, s in enumerate(states):
            uav_cells[i, 0] = s.ix
            uav_cells[i, 1] = s.iy
            head[i, k] = s.heading
        traj[:, k] = uav_cells
        tracks[k] = targets.pos_m
        # 1. sense
        reading = sensor.sense(k, uav_cells, targets.cells(scenario.cell_m, shape), rng_s)
        score.add(reading, k)
        score.close_step(k)
        # 2. fuse into the team map
        confirmations.extend(cim.observe(reading.obs, complete=True))
        if m.reads_map:
            cim.derive()  # the planner's map, here rather than in a timed decision
        # 3. plan, Jacobi-style against the peers' previous plans shifted to step k: one
        # table for every UAV (a UAV's own plan in it is ignored; none for a method that
        # reads no peers)
        peers = PeerTable(plans if m.uses_peers else {}, shift=1)
        new_plans: dict[int, Plan] = {}
        for i, s in enumerate(states):
            c0, t0 = time.thread_time(), time.perf_counter()
            p = m.decide(cim, i, s, peers)
            decision_s[k * n_u + i] = time.perf_counter() - t0
            decision_cpu_s[k * n_u + i] = time.thread_time() - c0
            new_plans[i] = p
        plans = new_plans
        if on_step is not None:
            on_step(k, plans, reading.obs)
        # 4. execute the first move
        states = [
            UavState(int(p.cells[0][0]), int(p.cells[0][1]), int(p.headings[0]))
            for p in (plans[i] for i in range(n_u))
        ]
        # 5. the world moves on
        cim.advance()
        targets.advance(scenario.step_s, rng_t)

    for i, s in enumerate(states):
        traj[i, steps] = (s.ix, s.iy)
        head[i, steps] = s.heading
    tracks[steps] = targets.pos_m
    return RunResult(
        method=method,
        seed=int(seed),
        targets_found=score.found_curve(),
        coverage=score.coverage_curve(),
        decision_s=decision_s,
        trajectories=traj,
        headings=head,
        target_tracks_m=tracks,
        report_xy_m=report,
        found_step=score.found_step,
        final_p=np.array(cim.p, dtype=np.float64, copy=True),
        confirmations=confirmations,
        wall_s=time.perf_counter() - t_wall,
        decision_cpu_s=decision_cpu_s,
        cell_m=float(scenario.cell_m),
        area_cells=None if area is None else score.n_cells,
        looks_outside_area=score.looks_outside,
    )
