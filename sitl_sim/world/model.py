"""The world's pure core: ground-truth targets, the sensing trigger and the scoring.

No Zenoh, no clock reads: :class:`WorldModel` is driven by vehicle truth samples and
the shared simulated time ``now_s`` passed in; :mod:`sitl_sim.world.cli` is the thin
process around it (decode ``truth/<uav>``, call :meth:`WorldModel.on_truth`, publish the
returned :class:`SensingEvent` as a ``DetectorReading`` on ``detect/<uav>``).

Ground truth
------------
The targets, the prior report and the target motion come from
:func:`sitl_sim.truth.draw.make_world` with the same seed, so a SITL run and a fast run on
the same scenario and seed have the same targets, the same report and the same target
motion. Sim time ``t`` on the shared clock is the fast sim's ``t = k * step_s`` (the
clock's epoch is the UAVs' entry; take-off happens in the first steps). The targets are
advanced **in whole steps**, ``step_s`` at each boundary ``k * step_s`` exactly as the fast
sim does, and a reading stamped with step ``k`` sees them where they are at
``k * step_s`` -- the fast sim's model. (Advancing in arbitrary clock increments would
move them along the same lines but draw their heading changes from the shared rng in a
different order when several fall in one call, so the runs would diverge.) Sensor noise
is drawn from the fast sim's sensor stream in the order the readings happen; with the
UAVs' readings of a step arriving in id order it is the fast sim's noise too.

Sensing trigger (what makes one SITL decision step one fast-sim step)
---------------------------------------------------------------------
A real onboard detector takes a reading of its footprint as the vehicle passes over a
cell. Here: a vehicle *visits* cell ``c`` when its horizontal distance to the centre of
``c`` becomes ``<= acceptance_radius_m`` (the same radius at which the agent counts the
cell as reached and takes its decision). At that moment the world takes **one**
reading of the footprint around ``c`` (:class:`sitl_sim.truth.sensor.Sensor`, p_d / p_f) and
latches ``c``; the trigger re-arms only when the vehicle is again farther than the
radius from the latched centre. So a vehicle flying centre-to-centre produces exactly
one reading per cell, like the fast sim's one reading per UAV per step, and a vehicle
loitering over a centre produces no repeats. Samples taken while disarmed or below
``min_sense_alt_m`` above the area origin (the scenario's ``origin_*``) neither trigger
nor latch. The reading is
stamped with the world's sim time and the decision step ``decision_step(now_s, step_s)``.
The radius must be below half a cell so that disks of neighbouring centres never
overlap.

Scoring (:class:`sitl_sim.truth.score.Score`, as the fast sim's)
-----------------------------------------------------------------
:attr:`WorldModel.score` takes every reading: ``targets_found`` counts distinct targets
truly detected at least once (with the step, time and UAV of each one's first true
detection); ``coverage`` is the fraction of cells observed at least once. Per-step curves
hold the values at the end of each step ``k`` (the clock passing ``(k + 1) * step_s``).
``min_separation_m`` is the smallest 3-D distance between two vehicles and
``separation_violations`` every approach under ``separation_alarm_m``
(:class:`sitl_sim.world.separation.SeparationMonitor`).

Bad input (unknown UAV, non-finite or impossible fields, positions outside the area,
samples older than the UAV's previous one) is rejected, counted per reason in
:attr:`WorldModel.rejected` and never changes the scores.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from protocol.config import ConfigError, doc
from protocol.errors import GeodesyError
from protocol.geodesy import AreaFrame
from protocol.mission import AreaAgentConfig, ScenarioConfig, decision_step
from sitl_sim.errors import SimError
from sitl_sim.truth.draw import make_world
from sitl_sim.truth.score import Score
from sitl_sim.truth.sensor import Sensor
from sitl_sim.world.record import MemoryRecord, RunRecord
from sitl_sim.world.separation import SeparationMonitor


@dataclass(frozen=True)
class WorldConfig:
    """Knobs of the world process (``swarm world``); TOML table ``[world]``."""

    min_sense_alt_m: float = field(
        default=10.0,
        metadata=doc("a vehicle lower than this above alt0_m (or disarmed) does not sense",
                     "m", lo=-1000.0),
    )
    tick_hz: float = field(
        default=50.0, metadata=doc("clock tick publish rate", "Hz (wall)", lo=1.0, hi=1000.0)
    )
    max_hold_wall_s: float = field(
        default=2.0,
        metadata=doc("lockstep: a clock hold is dropped (and counted) after this long",
                     "s (wall)", lo=0.01, hi=600.0),
    )
    track_period_s: float = field(
        default=5.0,
        metadata=doc("record a vehicle's trajectory point at most this often", "s (sim)",
                     lo=0.0),
    )
    sep_max_dt_s: float = field(
        default=1.0,
        metadata=doc("pair two vehicles' samples for min separation only if this close in "
                     "time", "s (sim)", lo=0.0, hi=60.0),
    )
    separation_alarm_m: float = field(
        default=100.0,
        metadata=doc("report every approach of two vehicles closer than this (swarm sitl "
                     "passes the search's min_separation_m)", "m", lo=0.0),
    )
    batch_wall_s: float = field(
        default=0.005,
        metadata=doc("the process folds the truth samples that arrive within this long as "
                     "one batch (cheaper; delays a reading's stamp by at most this)",
                     "s (wall)", lo=0.0, hi=0.1),
    )
    max_speed_mps: float = field(
        default=500.0,
        metadata=doc("ground speeds above this are rejected as invalid", "m/s", lo=1.0),
    )
    mavlink_position_hz: float = field(
        default=10.0,
        metadata=doc("--truth mavlink: GLOBAL_POSITION_INT rate asked of each vehicle",
                     "Hz (vehicle)", lo=0.1, hi=100.0),
    )
    mavlink_time_hz: float = field(
        default=4.0,
        metadata=doc("--truth mavlink: SYSTEM_TIME rate asked of each vehicle",
                     "Hz (vehicle)", lo=0.1, hi=50.0),
    )


@dataclass(frozen=True)
class SensingEvent:
    """One reading of one vehicle's footprint at one cell visit.

    ``cells`` (K, 2) int64 looked-at cells ``(ix, iy)``; ``detected`` (K,) bool;
    ``true_target_ids`` (D,) int64 sorted ids of the targets this reading truly detected.
    """

    uav: int
    step: int
    sim_time_s: float
    cell: tuple[int, int]
    cells: NDArray[np.int64]
    detected: NDArray[np.bool_]
    true_target_ids: NDArray[np.int64]


class TruthSample(NamedTuple):
    """One vehicle truth sample, as decoded from ``VehicleTruth`` (degrees, metres, s)."""

    uav: int
    t_s: float  # the vehicle's sim time of the sample
    lat_deg: float
    lon_deg: float
    alt_m: float  # above the WGS-84 ellipsoid
    armed: bool
    course_deg: float = 0.0
    groundspeed_mps: float = 0.0


@dataclass
class _UavTrack:
    last_t_s: float = -math.inf
    latched: tuple[int, int] | None = None
    pos_ned: tuple[float, float, float] | None = None  # north, east, down at last_t_s
    vel_ne: tuple[float, float] | None = None  # north, east m/s
    last_track_t_s: float = -math.inf
    samples: int = 0
    readings: int = 0


def area_frame(scenario: ScenarioConfig, cfg: WorldConfig | None = None) -> AreaFrame:
    """The scenario's :class:`AreaFrame`, anchored at the scenario's origin (``origin_*``:
    the one place the origin is defined; ``swarm world --origin`` overrides it there)."""
    return scenario.area_frame()


class WorldModel:
    """Ground truth + sensing trigger + scoring for one run. Not thread-safe: one caller.

    ``uav_ids``: the UAVs allowed to report truth (default ``0 .. n_uavs-1``).
    """

    def __init__(
        self,
        scenario: ScenarioConfig,
        seed: int,
        cfg: WorldConfig | None = None,
        *,
        uav_ids: Iterable[int] | None = None,
        record: RunRecord | None = None,
        acceptance_radius_m: float = AreaAgentConfig().acceptance_radius_m,
    ) -> None:
        self.cfg = cfg or WorldConfig()
        #: a cell is visited (sensed) when a vehicle is this close to its centre: the
        #: mission's acceptance radius (:class:`protocol.mission.AreaAgentConfig`)
        self.acceptance_radius_m = float(acceptance_radius_m)
        self.record: RunRecord = record if record is not None else MemoryRecord()
        self.scenario = scenario
        self.seed = int(seed)
        if not self.acceptance_radius_m < scenario.cell_m / 2.0:
            raise ConfigError(
                f"acceptance_radius_m: {self.acceptance_radius_m} m must be below half a "
                f"cell ({scenario.cell_m / 2.0} m)"
            )
        self.frame = area_frame(scenario, self.cfg)
        self.shape = scenario.shape
        self.step_s = scenario.step_s
        self.targets, self.report_xy_m, self._rng_t, self._rng_s = make_world(scenario, seed)
        self.sensor = Sensor(self.shape, scenario.p_d, scenario.p_f,
                             scenario.footprint_radius_cells)
        ids = range(scenario.n_uavs) if uav_ids is None else uav_ids
        self.uav_ids = tuple(sorted({int(u) for u in ids}))
        self._uav = {u: _UavTrack() for u in self.uav_ids}
        self.t_s = 0.0
        self._step = 0
        #: targets found and coverage (the readings so far; curves of the closed steps)
        self.score = Score(self.shape, len(self.targets))
        self.record.targets(0.0, self._target_snapshot())
        self.separation = SeparationMonitor(self.cfg.separation_alarm_m, self.cfg.sep_max_dt_s)
        self.rejected: Counter[str] = Counter()
        self._centres: dict[tuple[int, int], tuple[float, float]] = {}
        self.readings = 0
        self.samples = 0

    # --- time ---------------------------------------------------------------------------

    def _target_snapshot(self) -> list[list[float]]:
        return [[round(float(x), 2), round(float(y), 2)] for x, y in self.targets.pos_m]

    def advance(self, now_s: float) -> None:
        """Move the world to sim time ``now_s``; close every step boundary passed.

        At each boundary ``(k + 1) * step_s`` the curves get step ``k``'s values, the
        targets move one step and their positions are recorded. Times before the current
        one are ignored.
        """
        if not math.isfinite(now_s):
            raise SimError(f"now_s must be finite, got {now_s}")
        while (self._step + 1) * self.step_s <= now_s:
            boundary = (self._step + 1) * self.step_s
            self.score.close_step(self._step)
            self.targets.advance(self.step_s, self._rng_t)
            self._step += 1
            self.record.targets(boundary, self._target_snapshot())
        if now_s > self.t_s:
            self.t_s = now_s

    @property
    def step(self) -> int:
        """The decision step the world's time is in."""
        return self._step

    # --- truth --------------------------------------------------------------------------

    def reject(self, reason: str) -> None:
        """Count a rejected input (also used by the process for decode errors)."""
        self.rejected[reason] += 1

    def on_truth(
        self,
        uav: int,
        sample_time_s: float,
        lat_deg: float,
        lon_deg: float,
        alt_m: float,
        *,
        armed: bool,
        now_s: float,
        course_deg: float = 0.0,
        groundspeed_mps: float = 0.0,
    ) -> SensingEvent | None:
        """Fold one vehicle truth sample in; return the reading it triggered, if any.

        ``sample_time_s`` is the vehicle's sim time of the sample (for trajectories and
        separation); ``now_s`` the world's time (for targets and the stamp). ``alt_m`` is
        above the WGS-84 ellipsoid, like the area origin's ``alt0_m``. Invalid samples
        are rejected (counted) and return None.
        """
        s = TruthSample(uav, sample_time_s, lat_deg, lon_deg, alt_m, armed, course_deg,
                        groundspeed_mps)
        return self.on_truths([s], now_s)[0]

    def on_truths(self, samples: Sequence[TruthSample], now_s: float) -> list[SensingEvent | None]:
        """:meth:`on_truth` for a batch received by ``now_s``, in order (one result each).

        The geodetic conversions are done for the whole batch at once (the costly part);
        everything else is applied sample by sample, so the result is the same as calling
        :meth:`on_truth` for each.
        """
        out: list[SensingEvent | None] = [None] * len(samples)
        if not math.isfinite(now_s):
            raise SimError(f"now_s must be finite, got {now_s}")
        ok: list[int] = []
        for i, s in enumerate(samples):
            if s.uav not in self._uav:
                self.reject("unknown_uav")
            elif not (
                all(isinstance(v, (int, float)) and math.isfinite(v)
                    for v in (s.t_s, s.lat_deg, s.lon_deg, s.alt_m, s.course_deg,
                              s.groundspeed_mps))
                and 0.0 <= s.groundspeed_mps <= self.cfg.max_speed_mps
                and s.t_s >= 0.0
                and -90.0 <= s.lat_deg <= 90.0
                and -180.0 <= s.lon_deg <= 180.0
            ):
                self.reject("invalid")
            else:
                ok.append(i)
        if not ok:
            return out
        try:
            n_a, e_a, d_a = self._to_ned(samples, ok)
        except GeodesyError:
            # a point the area's frame cannot take (half a world away: a vehicle's position
            # before its first fix): convert one by one, reject only those
            good = []
            for i in ok:
                try:
                    self._to_ned(samples, [i])
                except GeodesyError:
                    self.reject("invalid")
                else:
                    good.append(i)
            if not good:
                return out
            ok = good
            n_a, e_a, d_a = self._to_ned(samples, ok)
        inside = np.atleast_1d(self.frame.contains_ned(n_a, e_a))
        ix_a = np.zeros(len(ok), dtype=np.int64)
        iy_a = np.zeros(len(ok), dtype=np.int64)
        if inside.any():
            cx, cy = self.frame.ned_to_cell(n_a[inside], e_a[inside])
            ix_a[inside] = cx
            iy_a[inside] = cy
        self.advance(now_s)
        for j, i in enumerate(ok):
            s = samples[i]
            st = self._uav[s.uav]
            if s.t_s < st.last_t_s:
                self.reject("stale")
                continue
            if not inside[j]:
                self.reject("out_of_area")
                st.latched = None
                continue
            north, east, down = float(n_a[j]), float(e_a[j]), float(d_a[j])
            out[i] = self._fold(s, st, (int(ix_a[j]), int(iy_a[j])), north, east, down, now_s)
        return out

    def _to_ned(self, samples: Sequence[TruthSample], idx: Sequence[int]
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """North, east, down (m, each (len(idx),)) of ``samples[idx]`` in the area's frame;
        :class:`GeodesyError` if one of them is not representable."""
        lat = np.array([samples[i].lat_deg for i in idx], dtype=np.float64)
        lon = np.array([samples[i].lon_deg for i in idx], dtype=np.float64)
        alt = np.array([samples[i].alt_m for i in idx], dtype=np.float64)
        n, e, d = self.frame.latlon_to_ned(lat, lon, alt)
        return np.atleast_1d(n), np.atleast_1d(e), np.atleast_1d(d)

    def _fold(
        self, s: TruthSample, st: _UavTrack, cell: tuple[int, int], north: float, east: float,
        down: float, now_s: float,
    ) -> SensingEvent | None:
        self.samples += 1
        st.samples += 1
        pos = (north, east, down)
        crs = math.radians(s.course_deg)
        vel = (s.groundspeed_mps * math.cos(crs), s.groundspeed_mps * math.sin(crs))
        self._separation(s.uav, s.t_s, pos)
        st.last_t_s = s.t_s
        st.pos_ned = pos
        st.vel_ne = vel
        if s.t_s - st.last_track_t_s >= self.cfg.track_period_s:
            self.record.track(s.uav, [round(s.t_s, 3), round(north, 1), round(east, 1),
                                      round(s.alt_m, 1)])
            st.last_track_t_s = s.t_s
        return self._trigger(s.uav, st, cell, north, east, s.alt_m, s.armed, now_s)

    def _centre(self, cell: tuple[int, int]) -> tuple[float, float]:
        c = self._centres.get(cell)
        if c is None:
            n, e = self.frame.cell_to_ned(cell[0], cell[1])
            c = self._centres[cell] = (float(n), float(e))
        return c

    def _separation(self, uav: int, t_s: float, pos: tuple[float, float, float]) -> None:
        self.separation.sample(uav, t_s, pos, (
            (other, ot.last_t_s, ot.pos_ned, ot.vel_ne) for other, ot in self._uav.items()
            if ot.pos_ned is not None and ot.vel_ne is not None))

    def _trigger(
        self, uav: int, st: _UavTrack, cell: tuple[int, int], north: float, east: float,
        alt_m: float, armed: bool, now_s: float,
    ) -> SensingEvent | None:
        ix, iy = cell
        cn, ce = self._centre(cell)
        d = math.hypot(north - cn, east - ce)
        if st.latched is not None:
            ln, le = self._centre(st.latched)
            if math.hypot(north - ln, east - le) > self.acceptance_radius_m:
                st.latched = None  # left the latched cell's disk: re-arm
        airborne = bool(armed) and (alt_m - self.frame.alt0_m) >= self.cfg.min_sense_alt_m
        if not airborne or d > self.acceptance_radius_m or st.latched == (ix, iy):
            return None
        st.latched = (ix, iy)
        return self._sense(uav, st, ix, iy, now_s)

    def _sense(self, uav: int, st: _UavTrack, ix: int, iy: int, now_s: float) -> SensingEvent:
        step = decision_step(now_s, self.step_s)
        tc = self.targets.cells(self.scenario.cell_m, self.shape)
        reading = self.sensor.sense(
            step, np.array([[ix, iy]], dtype=np.int64), tc, self._rng_s,
            uav_ids=np.array([uav], dtype=np.int64),
        )
        obs = reading.obs
        cells = np.stack([obs.ix, obs.iy], axis=1).astype(np.int64)
        self.score.add(reading, step, time_s=now_s, uav=uav)
        det = reading.true_detections
        self.readings += 1
        st.readings += 1
        self.record.visit(uav, [round(now_s, 3), step, ix, iy,
                                int(np.count_nonzero(obs.detected))])
        return SensingEvent(
            uav=uav,
            step=step,
            sim_time_s=float(now_s),
            cell=(ix, iy),
            cells=cells,
            detected=np.asarray(obs.detected, dtype=bool),
            true_target_ids=np.asarray(det, dtype=np.int64),
        )

    # --- results ------------------------------------------------------------------------

    def report(self) -> dict[str, Any]:
        """The world's results as plain JSON-able data (``world.json``'s core).

        The curves cover the closed steps plus the step in progress.
        """
        sc = self.score
        steps = [*sc.curve_steps, self._step]
        found = [*sc.curve_found, sc.targets_found]
        cov = [*sc.curve_coverage, sc.coverage]
        rec = self.record.load()
        return {
            "seed": self.seed,
            "sim_s": round(self.t_s, 3),
            "step_s": self.step_s,
            "steps": self._step + 1,
            "targets_found": sc.targets_found,
            "n_targets": len(self.targets),
            "coverage": sc.coverage,
            "curves": {"step": steps, "targets_found": found, "coverage": cov},
            "found_step": sc.found_step.tolist(),
            "found_time_s": [None if math.isnan(v) else round(float(v), 3)
                             for v in sc.found_time_s],
            "found_by": sc.found_by.tolist(),
            **self.separation.report(),
            "readings": self.readings,
            "truth_samples": self.samples,
            "rejected": dict(self.rejected),
            "rejected_total": int(sum(self.rejected.values())),
            "trajectories": {
                str(u): {"track_t_n_e_alt": rec["tracks"].get(u, []),
                         "visits_t_step_ix_iy_ndet": rec["visits"].get(u, []),
                         "samples": st.samples, "readings": st.readings}
                for u, st in self._uav.items()
            },
            "target_tracks": {"t_s": rec["target_t_s"], "xy_m": rec["target_xy_m"]},
            "report_xy_m": np.round(self.report_xy_m, 2).tolist(),
        }
