"""Cognitive information map (CIM) of §3: probability, uncertainty and pheromone maps.

One :class:`CIM` is one UAV's belief (or a team's, when every observation is
shared). All arrays have shape ``(nx, ny)`` and are indexed ``a[ix, iy]``.

A decision step has two halves:

* :meth:`CIM.observe` folds in the step's sensor looks (all stamped ``cim.step``):

  - **Bayes (eq. 7)** per look. Looks at one cell in one step are independent given
    the cell's state, so ``d`` detections and ``n`` misses multiply the odds by
    ``(p_d/p_f)^d ((1-p_d)/(1-p_f))^n``. The update is computed from these integer
    counts in closed form, which makes it independent of the order of arrival.
  - **Uncertainty (eq. 1)**: ``chi <- mu^n chi`` for ``n`` looks.
  - **Repulsion release (eq. 5)**: ``n_xy d_r`` with ``n_xy`` the looks at the cell in
    this step ("the last period"); ``visits`` (``N_p`` of eq. 3) keeps the cumulative
    count and ``last_visit_step`` (``t_xy`` of eq. 2) the last step with a look.
  - **Confirmation and hand-over** (see below).

* :meth:`CIM.advance` ends the step:

  - **Attractant release (eq. 4)**: ``k_xy d_a`` with ``k_xy = 1`` where the cell has not
    been looked at for more than ``T_0`` steps (eq. 2), 0 otherwise.
  - **Propagation and evaporation (eqs. 4-5)**: ``s <- (1-E)[(1-G) s + g]`` with
    ``g`` = ``G/8`` of each of the 8 neighbours' pheromone; what would propagate
    across the area's edge is lost (pheromone is a property of cells in the area).
    Eq. 6's net pheromone ``s_a - s_r`` is what the planner uses (eq. 29).
  - **Prediction (eqs. 19-24)** every ``m = round(cfg.prediction_interval_s / step_s)``
    steps (at the end of steps ``k`` with ``(k + 1) % m == 0``), when
    ``cfg.use_prediction``; see :mod:`autonomy.core.prediction`.
  - ``step += 1``.

Probabilities are clamped to ``[p_min, p_max]`` after every update, so they stay in
``(0, 1)`` and never lock at exactly 0 or 1.

Found targets and false alarms. With ``p_f = 0.05`` most detections are false alarms
(a UAV looks at ~1/6400 of the area per step, targets fill 10/6400 of it: ~150 false
alarms against ~5 true detections in a 1000-step, 3-UAV run). A single detection
raises a ring-prior cell from ~4e-3 to ~0.07. A detection is **confirmed** when the
posterior of its cell (eq. 7) reaches ``cfg.confirm_p`` (0.5: two detections in one
step, or one detection on an already likely cell, p >= ~0.05). A confirmed target is
reported as a :class:`Confirmation`, kept in ``cim.confirmations``.

**Hand-over** (``cfg.handover_on_detection``, default on): after *every* detection the
cell's probability is lowered to ``cfg.handover_p`` (the background), whether it was
confirmed or not. Reason: the search's goal is distinct targets, and under the sensor
model a detection in a cell that holds a target finds it, so after a detection the
cell holds no *unfound* target either way -- if the detection was true the target is
found, if it was false there was none. Leaving the posterior (~0.07) in place makes a
horizon planner fly ~8-step loops back to re-look, 95% of the time at a false alarm
(measured in ``docs/results/README.md``, *Search defaults*). So a false alarm never traps
the planner; it costs the cell's small prior mass.
With hand-over off (the earlier rule) only confirmed detections are handed over, and
a false alarm attracts for one re-look: a miss then drops the cell to ~8e-3.
(Tracking a handed-over target is outside this method; the target may be found again
later as a new detection.)

Determinism. :meth:`observe` may be called several times in one step (own looks,
then peers' as they arrive): the map after the calls is always the map obtained
from the step's start state and the canonical union of all of the step's
observations, bit for bit, because each call recomputes the step from a snapshot.
So agents that share every observation hold bit-identical maps
(:meth:`CIM.digest`), and ``cim.confirmations`` is the same list. A confirmation
already returned by an earlier call of the same step is not returned again. (Corner
case: if later looks of the same step at the same cell contradict it, a confirmation
returned early is dropped from ``cim.confirmations``, whose contents are what one
call with all the looks would have produced; the caller already holds the early one.)
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from autonomy.core.config import SearchConfig
from autonomy.core.prediction import predict, transition_kernel
from autonomy.errors import MapError, ObservationError

#: ``last_visit_step`` of a cell that was never looked at
NEVER = np.iinfo(np.int64).min // 2

_NEIGHBOURS8 = np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]], dtype=np.float64) / 8.0

_FIELDS = ("step", "uav", "ix", "iy", "detected")


@dataclass(frozen=True)
class Observations:
    """Sensor looks, each at one cell, stamped with the decision step. All arrays shape (K,).

    ``step``: decision step of the look; ``uav``: id of the looking UAV; ``ix``, ``iy``: the
    cell; ``detected``: the sensor reported a target there. ``lr`` (optional): the
    likelihood ratio of each look's outcome, P(outcome | a target in the cell) /
    P(outcome | none), from a reading that states its own confidence
    (:class:`protocol.messages.DetectorReading`); NaN, or ``lr`` None, means the map's
    sensor model: ``p_d / p_f`` for a detection, ``(1 - p_d) / (1 - p_f)`` for a miss.
    """

    step: NDArray[np.int64]
    uav: NDArray[np.int64]
    ix: NDArray[np.int64]
    iy: NDArray[np.int64]
    detected: NDArray[np.bool_]
    lr: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        arrs = [np.asarray(getattr(self, f)) for f in _FIELDS]
        shapes = {a.shape for a in arrs}
        if len(shapes) != 1 or arrs[0].ndim != 1:
            raise ObservationError(f"observation arrays must share one (K,) shape, got {shapes}")
        for f, a in zip(_FIELDS, arrs, strict=True):
            if f == "detected":
                if a.dtype != np.bool_:
                    raise ObservationError(f"detected must be bool, got {a.dtype}")
                conv = a
            else:
                if a.size and not np.issubdtype(a.dtype, np.integer):
                    raise ObservationError(f"{f} must be integers, got {a.dtype}")
                conv = a.astype(np.int64, copy=False)
            object.__setattr__(self, f, conv)
        if self.lr is not None:
            lr = np.asarray(self.lr, dtype=np.float64)
            if lr.shape != arrs[0].shape:
                raise ObservationError(f"lr must have shape {arrs[0].shape}, got {lr.shape}")
            ok = np.isnan(lr) | (np.isfinite(lr) & (lr > 0))
            if not np.all(ok):
                raise ObservationError("lr must be > 0 and finite (NaN: the sensor model)")
            object.__setattr__(self, "lr", lr)

    def select(self, mask: NDArray[np.bool_] | NDArray[np.int64]) -> Observations:
        """The looks picked by a boolean mask or an index array (``lr`` kept)."""
        return Observations(*(getattr(self, f)[mask] for f in _FIELDS),  # type: ignore[arg-type]
                            lr=None if self.lr is None else self.lr[mask])

    def __len__(self) -> int:
        return int(self.ix.shape[0])

    @staticmethod
    def empty() -> Observations:
        z = np.zeros(0, dtype=np.int64)
        return Observations(z, z.copy(), z.copy(), z.copy(), np.zeros(0, dtype=np.bool_))

    @staticmethod
    def concat(parts: Sequence[Observations]) -> Observations:
        if not parts:
            return Observations.empty()
        lr = None
        if any(o.lr is not None for o in parts):
            lr = np.concatenate([o.lr if o.lr is not None else np.full(len(o), np.nan)
                                 for o in parts])
        return Observations(
            *(np.concatenate([getattr(o, f) for o in parts]) for f in _FIELDS),  # type: ignore[arg-type]
            lr=lr,
        )

    def canonical(self) -> Observations:
        """Sorted by ``(step, uav, ix, iy, detected, lr)``: the order of arrival never
        matters (sums over a cell's looks then run in one order, so they are bit-exact)."""
        if self.lr is None:
            order = np.lexsort((self.detected, self.iy, self.ix, self.uav, self.step))
        else:
            order = np.lexsort((self.lr, self.detected, self.iy, self.ix, self.uav, self.step))
        return self.select(order)


@dataclass(frozen=True)
class Confirmation:
    """A detection confirmed as a target and handed over: step, cell and the posterior."""

    step: int
    ix: int
    iy: int
    p: float


class CIM:
    """Cognitive information map (§3) of one UAV (or of a team sharing every observation).

    Attributes (arrays ``(nx, ny)``): ``p`` target-existence probability (eq. 7, 24);
    ``chi`` uncertainty (eq. 1, starts at 1); ``s_a``, ``s_r`` attractant and repulsion
    pheromones (eqs. 4-5); ``last_visit_step`` last step with a look (``NEVER`` if none);
    ``visits`` cumulative looks (``N_p``, eq. 3). ``step`` is the current decision step,
    ``confirmations`` every confirmation so far.
    """

    def __init__(
        self,
        shape: tuple[int, int],
        cfg: SearchConfig,
        *,
        cell_m: float,
        step_s: float,
        prior_p: NDArray | None = None,
        step: int = 0,
    ) -> None:
        nx, ny = int(shape[0]), int(shape[1])
        if nx < 1 or ny < 1:
            raise MapError(f"grid shape must be positive, got {shape}")
        if not (cell_m > 0 and step_s > 0):
            raise MapError(f"cell_m and step_s must be > 0, got {cell_m}, {step_s}")
        self.shape = (nx, ny)
        self.cfg = cfg
        self.cell_m = float(cell_m)
        self.step_s = float(step_s)
        self.step = int(step)
        if prior_p is None:
            p = np.full(self.shape, cfg.prior_background_p, dtype=np.float64)
        else:
            p = np.array(prior_p, dtype=np.float64)
            if p.shape != self.shape:
                raise MapError(f"prior_p has shape {p.shape}, expected {self.shape}")
            if not np.all(np.isfinite(p)) or np.any(p < 0) or np.any(p > 1):
                raise MapError("prior_p must be finite probabilities in [0, 1]")
        self.p = np.clip(p, cfg.p_min, cfg.p_max)
        self.chi = np.ones(self.shape, dtype=np.float64)
        # Start the attractant at the steady state of a never-visited interior cell,
        # (1 - E_a) d_a / E_a, so the first steps see no start-up transient.
        e_a = cfg.attract_evaporation
        s0 = (1.0 - e_a) * cfg.attract_release / e_a if e_a > 0 else 0.0
        self.s_a = np.full(self.shape, s0, dtype=np.float64)
        self.s_r = np.zeros(self.shape, dtype=np.float64)
        self.last_visit_step = np.full(self.shape, NEVER, dtype=np.int64)
        self.visits = np.zeros(self.shape, dtype=np.int64)
        self.confirmations: list[Confirmation] = []
        self.pred_every_steps = max(1, int(round(cfg.prediction_interval_s / self.step_s)))
        self.kernel: NDArray[np.float64] | None = None
        if cfg.use_prediction:
            self.kernel = transition_kernel(
                self.cell_m, cfg.target_speed_mps, self.pred_every_steps * self.step_s, cfg
            )
        self._pending: list[Observations] = []
        self._smooth_cache: dict[float, tuple[str, NDArray[np.float64]]] = {}
        self._base: tuple[NDArray, ...] | None = None
        self._returned: set[tuple[int, int]] = set()
        self._n_conf_base = 0

    # -- observations -----------------------------------------------------------------------

    def _check(self, obs: Observations) -> None:
        if not isinstance(obs, Observations):
            raise ObservationError(f"expected Observations, got {type(obs).__name__}")
        if len(obs) == 0:
            return
        bad_step = obs.step != self.step
        if np.any(bad_step):
            got = sorted(set(obs.step[bad_step].tolist()))[:5]
            raise ObservationError(f"observations stamped {got} given to a map at step {self.step}")
        nx, ny = self.shape
        out = (obs.ix < 0) | (obs.ix >= nx) | (obs.iy < 0) | (obs.iy >= ny)
        if np.any(out):
            i = int(np.flatnonzero(out)[0])
            raise ObservationError(
                f"observation cell ({obs.ix[i]}, {obs.iy[i]}) outside the {nx}x{ny} grid"
            )

    def observe(self, obs: Observations) -> list[Confirmation]:
        """Fold in observations stamped ``self.step`` (eq. 7 Bayes, eq. 1, pheromone release).

        Returns the new confirmations (sorted by cell). Raises :class:`ObservationError`
        (and changes nothing) on a wrong step stamp or a cell outside the grid.
        """
        self._check(obs)
        if len(obs) == 0:
            return []
        if self._base is None:
            self._base = (
                self.p.copy(),
                self.chi.copy(),
                self.s_r.copy(),
                self.last_visit_step.copy(),
                self.visits.copy(),
            )
            self._n_conf_base = len(self.confirmations)
        else:
            self.p, self.chi, self.s_r, self.last_visit_step, self.visits = (
                a.copy() for a in self._base
            )
            del self.confirmations[self._n_conf_base :]
        self._pending.append(obs)
        allobs = Observations.concat(self._pending).canonical()
        confs = self._apply(allobs)
        self.confirmations.extend(confs)
        new = [c for c in confs if (c.ix, c.iy) not in self._returned]
        self._returned.update((c.ix, c.iy) for c in new)
        return new

    def _apply(self, obs: Observations) -> list[Confirmation]:
        cfg = self.cfg
        nx, ny = self.shape
        flat = obs.ix * ny + obs.iy
        n_det = np.bincount(flat[obs.detected], minlength=nx * ny).reshape(self.shape)
        n_look = np.bincount(flat, minlength=nx * ny).reshape(self.shape)
        n_miss = n_look - n_det
        seen = n_look > 0
        d = n_det[seen].astype(np.float64)
        m = n_miss[seen].astype(np.float64)
        p0 = self.p[seen]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            if obs.lr is None or np.all(np.isnan(obs.lr)):
                # eq. 7 applied d + m times: posterior odds = prior odds * L1 / L0
                log_l1 = d * np.log(cfg.p_d) + m * np.log1p(-cfg.p_d)
                log_l0 = d * np.log(cfg.p_f) + m * np.log1p(-cfg.p_f)
            else:
                # eq. 7 with each look's own likelihood ratio (a reading's confidence):
                # posterior odds = prior odds * prod(lr); NaN looks use the sensor model
                model = np.where(obs.detected, np.log(cfg.p_d) - np.log(cfg.p_f),
                                 np.log1p(-cfg.p_d) - np.log1p(-cfg.p_f))
                w = np.where(np.isnan(obs.lr), model, np.log(obs.lr))
                log_l1 = np.bincount(flat, weights=w, minlength=nx * ny).reshape(
                    self.shape)[seen]
                log_l0 = np.zeros_like(log_l1)
            ratio = np.exp(log_l0 - log_l1) * ((1.0 - p0) / p0)
            post = 1.0 / (1.0 + ratio)
        post = np.where(np.isnan(post), p0, post)  # contradictory evidence with p_d=1, p_f=0
        self.p[seen] = np.clip(post, cfg.p_min, cfg.p_max)
        # eq. 1
        self.chi[seen] *= cfg.mu ** n_look[seen].astype(np.float64)
        # eq. 5 release term n_xy d_r; eqs. 2-3 bookkeeping
        self.s_r[seen] += n_look[seen] * cfg.repulse_release
        self.last_visit_step[seen] = self.step
        self.visits += n_look
        # confirmation + hand-over
        confs: list[Confirmation] = []
        hit = (n_det > 0) & (self.p >= cfg.confirm_p)
        for ix, iy in zip(*np.nonzero(hit), strict=True):
            confs.append(Confirmation(self.step, int(ix), int(iy), float(self.p[ix, iy])))
        if confs:
            self.p[hit] = np.clip(cfg.handover_p, cfg.p_min, cfg.p_max)
        if cfg.handover_on_detection:
            # A detection in a cell that holds a target finds it (the sensor model), so
            # whether true or false the cell holds no *unfound* target afterwards.
            det = n_det > 0
            self.p[det] = np.clip(np.minimum(self.p[det], cfg.handover_p), cfg.p_min,
                                  cfg.p_max)
        return confs

    # -- time -------------------------------------------------------------------------------

    def advance(self) -> None:
        """End the step: pheromone release/propagation/evaporation (eqs. 2-6); motion
        prediction (eqs. 19-24) if ``cfg.use_prediction`` and due; ``step += 1``."""
        cfg = self.cfg
        k = (self.step - self.last_visit_step) > cfg.revisit_steps  # eq. 2
        self.s_a = self._spread(
            self.s_a + k * cfg.attract_release, cfg.attract_propagation, cfg.attract_evaporation
        )
        self.s_r = self._spread(self.s_r, cfg.repulse_propagation, cfg.repulse_evaporation)
        if self.kernel is not None and (self.step + 1) % self.pred_every_steps == 0:
            self.p = np.clip(predict(self.p, self.kernel), cfg.p_min, cfg.p_max)
        self.step += 1
        self._pending = []
        self._base = None
        self._returned = set()

    @staticmethod
    def _spread(s: NDArray[np.float64], g: float, e: float) -> NDArray[np.float64]:
        """Eqs. 4-5 after release: ``(1 - E) [(1 - G) s + G/8 sum_neighbours s]``."""
        inflow = ndimage.convolve(s, _NEIGHBOURS8, mode="constant", cval=0.0)
        return (1.0 - e) * ((1.0 - g) * s + g * inflow)

    # -- derived maps -----------------------------------------------------------------------

    def relative_mass(self, sigma_cells: float) -> NDArray[np.float64]:
        """``p`` smoothed with a Gaussian of ``sigma_cells`` (reflecting edges), divided by
        the map's mean: > 1 where more target mass than average lies within ~sigma.

        The planner's terminal value (see :mod:`autonomy.core.planner`). Cached until ``p``
        changes; read-only.
        """
        key = float(sigma_cells)
        tag = hashlib.sha1(self.p.tobytes()).hexdigest()
        hit = self._smooth_cache.get(key)
        if hit is not None and hit[0] == tag:
            return hit[1]
        mean = float(self.p.mean())
        sm = ndimage.gaussian_filter(self.p, key, mode="reflect", truncate=3.0) / mean
        sm.setflags(write=False)
        self._smooth_cache = {key: (tag, sm)}
        return sm

    # -- snapshots --------------------------------------------------------------------------

    def copy(self) -> CIM:
        """An independent copy (six ``(nx, ny)`` array copies; the kernel is shared)."""
        out = CIM.__new__(CIM)
        out.__dict__.update(self.__dict__)
        for name in ("p", "chi", "s_a", "s_r", "last_visit_step", "visits"):
            setattr(out, name, getattr(self, name).copy())
        out.confirmations = list(self.confirmations)
        out._pending = list(self._pending)
        out._base = None if self._base is None else tuple(a.copy() for a in self._base)
        out._returned = set(self._returned)
        out._smooth_cache = dict(self._smooth_cache)
        return out

    def digest(self) -> str:
        """SHA-256 of the map state (step and every array), for cross-agent divergence checks."""
        h = hashlib.sha256()
        h.update(np.array([self.step, *self.shape], dtype=np.int64).tobytes())
        for a in (self.p, self.chi, self.s_a, self.s_r, self.last_visit_step, self.visits):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()

    def max_divergence(self, other: CIM) -> float:
        """Largest absolute difference of ``p``, ``chi``, ``s_a``, ``s_r`` between two maps."""
        if other.shape != self.shape:
            raise MapError(f"maps of shapes {self.shape} and {other.shape} differ")
        return float(
            max(
                np.max(np.abs(getattr(self, n) - getattr(other, n)))
                for n in ("p", "chi", "s_a", "s_r")
            )
        )
