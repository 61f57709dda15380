"""The benchmark's ceiling, ``oracle``: a searcher without flight constraints that holds
the exact Bayesian belief about each target.

Not a way to fly: an upper bound to measure the planners against. Each step it looks at
the ``n_uavs`` footprints (the scenario's sensor, ``footprint_radius_cells``) where its
belief holds the most probability, anywhere in the area -- jumping, not flying -- and
senses them with the same sensor and random streams as :func:`sitl_sim.fastsim.run`: the
same targets, report and target motion for the same seed.

The belief is exact for the benchmark's world, up to sampling: each reported target is a
cloud of particles (:class:`sitl_sim.truth.targets.Targets`, the true motion model: speed
uniform in the scenario's range, Poisson heading changes, reflecting edges) started at the
report plus its Gaussian error and moved over the report's age, with a weight ``w_j``: the
probability that the target is still to be found. A step's looks multiply each particle's
weight by the likelihood ratio of its cell (eq. 7 per particle) and update ``w_j`` as
:class:`autonomy.core.belief.TargetBelief` does; a detection hands over the particles in
its cell (a detection in a cell that holds a target finds it, under the sensor model).
Clouds are resampled (systematic) when their effective size falls below half. The oracle's
own randomness (particles, resampling) comes from a fourth stream of the seed.

It is scored as the fast simulation is (:class:`sitl_sim.truth.score.Score`) and returns a
:class:`sitl_sim.fastsim.RunResult` like every method (trajectories are the looked-at
centre cells, headings 0; no confirmations).
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from protocol.mission import ScenarioConfig
from sitl_sim.errors import SimError
from sitl_sim.fastsim import RunResult
from sitl_sim.truth.draw import make_world
from sitl_sim.truth.score import Score
from sitl_sim.truth.sensor import Sensor
from sitl_sim.truth.targets import Targets

#: the bench's name of the method
ORACLE = "oracle"
#: particles per reported target
PARTICLES = 1000


def _footprint_sums(p: NDArray[np.float64], r: int) -> NDArray[np.float64]:
    """The sum of ``p`` over each cell's (2r+1)^2 footprint (clipped at the edges)."""
    if r <= 0:
        return p
    c = np.pad(np.pad(p, r).cumsum(0).cumsum(1), ((1, 0), (1, 0)))
    k = 2 * r + 1
    return c[k:, k:] - c[:-k, k:] - c[k:, :-k] + c[:-k, :-k]


def best_cells(p: NDArray[np.float64], n: int, r: int,
               centres: NDArray[np.bool_] | None = None) -> NDArray[np.int64]:
    """``n`` centre cells (n, 2) whose footprints hold the most of ``p``, picked greedily
    without overlap (each pick's footprint is removed before the next); ``centres`` (nx,
    ny) bool, if given: the cells a centre may be (see :func:`area_centres`)."""
    q = p.copy()
    out = np.zeros((n, 2), dtype=np.int64)
    nx, ny = p.shape
    for i in range(n):
        sums = _footprint_sums(q, r)
        if centres is not None:
            sums = np.where(centres, sums, -np.inf)
        ix, iy = np.unravel_index(int(np.argmax(sums)), q.shape)
        out[i] = (ix, iy)
        q[max(0, ix - r):min(nx, ix + r + 1), max(0, iy - r):min(ny, iy + r + 1)] = 0.0
    return out


def area_centres(area: NDArray[np.bool_], r: int) -> NDArray[np.bool_]:
    """The cells (nx, ny) of ``area`` whose footprint of radius ``r`` lies inside it (the
    grid's edge clips a footprint, as the sensor's does)."""
    a = np.asarray(area, dtype=bool)
    if r <= 0:
        return a
    return ndimage.binary_erosion(a, structure=np.ones((2 * r + 1, 2 * r + 1), dtype=bool),
                                  border_value=1)


class ParticleBelief:
    """One weighted particle cloud per reported target, and its weight ``w`` (module
    docstring). All clouds move as one :class:`Targets` of ``T * n`` particles; target
    ``j`` owns the block ``j * n .. (j + 1) * n``."""

    def __init__(self, scenario: ScenarioConfig, report_xy_m: NDArray[np.float64],
                 rng: np.random.Generator, n: int = PARTICLES) -> None:
        self.sc = scenario
        self.shape = scenario.shape
        self.rng = rng
        self.n = n
        w_m, h_m = scenario.area_m
        rep = np.asarray(report_xy_m, dtype=np.float64).reshape(-1, 2)
        t = len(rep)
        pos = np.repeat(rep, n, axis=0) + rng.normal(0.0, scenario.report_sigma_m, (t * n, 2))
        pos = np.clip(pos, 0.0, (w_m, h_m))  # the target is known to be inside
        self.cloud = Targets(
            pos, rng.uniform(0.0, 2 * np.pi, t * n),
            rng.uniform(scenario.target_speed_min_mps, scenario.target_speed_max_mps, t * n),
            (w_m, h_m), heading_change_mean_s=scenario.heading_change_mean_s,
            heading_change_max_rad=np.deg2rad(scenario.heading_change_max_deg), rng=rng)
        self.cloud.advance(scenario.report_age_s, rng)
        self.owner = np.repeat(np.arange(t), n)
        self.pw = np.full(t * n, 1.0 / n)  # particle weights, summing to 1 per target
        self.w = np.ones(t)

    def _flat(self) -> NDArray[np.int64]:
        c = self.cloud.cells(self.sc.cell_m, self.shape)
        return c[:, 0] * self.shape[1] + c[:, 1]

    def p_map(self) -> NDArray[np.float64]:
        """``sum_j w_j q_j``: the probability map the oracle looks by."""
        nx, ny = self.shape
        mass = np.bincount(self._flat(), weights=self.w[self.owner] * self.pw,
                           minlength=nx * ny)
        return mass.astype(np.float64, copy=False).reshape(self.shape)

    def observe(self, f: NDArray[np.float64], detected: NDArray[np.bool_]) -> None:
        """Eq. 7 per particle with the per-cell likelihood factors ``f`` (nx, ny), then the
        hand-over of the particles in the ``detected`` cells (nx, ny)."""
        t = len(self.w)
        cells = self._flat()
        pw = self.pw * f.ravel()[cells]
        tot = np.bincount(self.owner, weights=pw, minlength=t)  # 1 + sum_y q(y)(f(y) - 1)
        s = tot - 1.0
        w = self.w * (1.0 + s) / (1.0 + self.w * s)
        pw = pw / tot[self.owner]
        gone = detected.ravel()[cells]
        if gone.any():  # found if it was there: w loses q(x), the cloud loses x
            q_found = np.bincount(self.owner, weights=pw * gone, minlength=t)
            w = w * (1.0 - q_found)
            keep = np.where(q_found < 1.0, 1.0 - q_found, 1.0)
            pw = np.where(gone & (q_found[self.owner] < 1.0), 0.0, pw) / keep[self.owner]
        self.w = np.clip(w, 0.0, 1.0)
        self.pw = pw
        ess = 1.0 / np.bincount(self.owner, weights=pw * pw, minlength=t)
        for j in np.flatnonzero(ess < 0.5 * self.n):
            self._resample(int(j))

    def _resample(self, j: int) -> None:
        n = self.n
        block = slice(j * n, (j + 1) * n)
        u = (self.rng.random() + np.arange(n)) / n
        idx = j * n + np.minimum(np.searchsorted(np.cumsum(self.pw[block]), u), n - 1)
        c = self.cloud
        for name in ("pos_m", "course_rad", "speed_mps", "next_change_s", "n_heading_changes"):
            a = getattr(c, name)
            a[block] = a[idx].copy()
        self.pw[block] = 1.0 / n

    def advance(self, dt_s: float) -> None:
        self.cloud.advance(dt_s, self.rng)


def run_oracle(scenario: ScenarioConfig, seed: int,
               area: NDArray[np.bool_] | None = None) -> RunResult:
    """One run of the ceiling (module docstring), deterministic from ``seed``; in the search
    area ``area`` (nx, ny) bool, if given: it looks only where its footprint lies inside it
    and its coverage is of the area's cells."""
    t_wall = time.perf_counter()
    shape = scenario.shape
    nx, ny = shape
    n_u, n_t, steps = scenario.n_uavs, scenario.n_targets, scenario.steps
    targets, report, rng_t, rng_s = make_world(scenario, seed)
    rng_o = np.random.default_rng(np.random.SeedSequence(seed).spawn(4)[3])
    belief = ParticleBelief(scenario, report, rng_o)
    sensor = Sensor(shape, scenario.p_d, scenario.p_f, scenario.footprint_radius_cells)
    l_det = np.log(scenario.p_d / scenario.p_f)
    l_miss = np.log((1.0 - scenario.p_d) / (1.0 - scenario.p_f))
    traj = np.zeros((n_u, steps + 1, 2), dtype=np.int64)
    tracks = np.zeros((steps + 1, n_t, 2), dtype=np.float64)
    decision_s = np.zeros(steps * n_u, dtype=np.float64)
    score = Score(shape, n_t, area)
    centres = None if area is None else area_centres(area, scenario.footprint_radius_cells)
    if centres is not None and not centres.any():
        raise SimError("oracle: no cell of the area holds a whole footprint")
    for k in range(steps):
        tracks[k] = targets.pos_m
        t0 = time.perf_counter()
        cells = best_cells(belief.p_map(), n_u, scenario.footprint_radius_cells, centres)
        decision_s[k * n_u:(k + 1) * n_u] = (time.perf_counter() - t0) / n_u
        traj[:, k] = cells
        reading = sensor.sense(k, cells, targets.cells(scenario.cell_m, shape), rng_s)
        score.add(reading, k)
        score.close_step(k)
        obs = reading.obs
        flat = obs.ix * ny + obs.iy
        f = np.exp(np.bincount(flat, weights=np.where(obs.detected, l_det, l_miss),
                               minlength=nx * ny)).reshape(shape)
        detected = np.bincount(flat[obs.detected], minlength=nx * ny).reshape(shape) > 0
        belief.observe(f, detected)
        belief.advance(scenario.step_s)
        targets.advance(scenario.step_s, rng_t)
    traj[:, steps] = traj[:, max(steps - 1, 0)]
    tracks[steps] = targets.pos_m
    return RunResult(
        method=ORACLE, seed=int(seed), targets_found=score.found_curve(),
        coverage=score.coverage_curve(),
        decision_s=decision_s, trajectories=traj,
        headings=np.zeros((n_u, steps + 1), dtype=np.int64), target_tracks_m=tracks,
        report_xy_m=report, found_step=score.found_step, final_p=belief.p_map(),
        confirmations=[], wall_s=time.perf_counter() - t_wall, cell_m=float(scenario.cell_m),
        area_cells=None if area is None else score.n_cells,
        looks_outside_area=score.looks_outside)
