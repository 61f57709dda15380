"""Cognitive information map (CIM) of §3: probability, uncertainty and pheromone maps.

One :class:`CIM` is one UAV's belief (or a team's, when every observation is shared). All
arrays have shape ``(nx, ny)`` and are indexed ``a[ix, iy]``; ``step`` is the decision step.

A decision step has two halves:

* :meth:`CIM.observe` folds in the step's looks (all stamped ``cim.step``): Bayes (eq. 7)
  in closed form from each cell's counts of detections and misses, so independent of the
  order of arrival; uncertainty ``chi <- mu^n chi`` for ``n`` looks (eq. 1); the repulsion
  release ``n d_r`` (eq. 5); ``visits`` (``N_p``, eq. 3) and ``last_visit_step`` (``t_xy``,
  eq. 2); confirmation and hand-over (below).
* :meth:`CIM.advance` ends it: attractant release ``d_a`` where a cell has not been looked
  at for more than ``T_0`` steps (eqs. 2, 4); propagation and evaporation ``s <- (1-E)
  [(1-G) s + G/8 sum of the 8 neighbours]`` (eqs. 4-5; what would cross the grid's edge is
  lost); when ``cfg.use_prediction``, prediction (eqs. 19-24, :mod:`autonomy.core.prediction`)
  on every step with the one-step kernel (``cfg.prediction_every_step``) or every
  ``round(prediction_interval_s / step_s)`` steps with the interval kernel; ``step += 1``.

Probabilities are clamped to ``[p_min, p_max]`` after every update, so they never lock at
0 or 1. The planner reads ``p``, ``chi`` and the net pheromone ``s_a - s_r`` (eq. 6).

The probability map has two models (``cfg.belief``):

* ``"targets"``: ``p`` is the sum of the components of
  :class:`~autonomy.core.belief.TargetBelief` -- one spread per reported target and a
  background -- which eq. 7 updates per component from the product of each cell's looks'
  likelihood ratios. Confirmation takes a second look: the evidence map ``ev`` is eq. 7 per
  cell with every detection kept (predicted with
  :func:`~autonomy.core.prediction.evidence_kernel`), and a detection confirms where ``ev``
  reaches ``cfg.confirm_p`` (one detection of a prior cell gives ~0.07, so a lone false
  alarm never does; a reading's own likelihood ratio counts as its confidence). A new
  confirmation starts a track (``track_q``: that target's position belief, predicted each
  step and updated by every later look; :meth:`CIM.confirmed`); a confirmation where a
  track gives ``>= cfg.track_gate`` is that target seen again. A confirmed target is handed
  over: each component's whole spread goes down by the probability that it was the one
  found. With ``cfg.handover_on_detection`` every other detected cell loses its mass in
  the belief too (whatever target was there is found) while ``ev`` keeps the detection;
  where ``ev`` reaches ``cfg.revisit_p`` the planner's map shows at least ``ev``
  (:meth:`CIM.planner_map`), so the planner comes back for the confirming look.
* ``"cells"``: eq. 7 cell by cell on ``p``. A detection confirms where its cell's posterior
  reaches ``cfg.confirm_p``, and the cell drops to ``cfg.handover_p``; with
  ``cfg.handover_on_detection`` so does every detected cell (under the sensor model a
  detection in a cell that holds a target finds it, so the cell holds no *unfound* target
  afterwards).

Confirmations are :class:`~autonomy.core.confirmed.Confirmation` events, kept in
``cim.confirmations``. An operator's search area (:meth:`CIM.apply_area`) keeps the map
and the plans to a cell mask.

Determinism. :meth:`observe` may be called several times in one step (own looks, then
peers' as they arrive): each call recomputes the step from its start state and the
canonical union of all of the step's looks, so the map is bit for bit the one a single
call with all of them gives, and agents that share every look hold bit-identical maps
(:meth:`CIM.digest`). A confirmation returned by an earlier call of the same step is not
returned again (if later looks of the step contradict it, it is dropped from
``cim.confirmations``, which always holds what one call with all the looks would give).
"""

from __future__ import annotations

import hashlib

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from autonomy.core import grid
from autonomy.core.belief import TargetBelief
from autonomy.core.confirmed import SIGHTING_STEPS, Confirmation, TargetEstimate, Track, estimate
from autonomy.core.evidence import LookedCells, bayes_cells, log_lr, model_constants, uavs_near
from autonomy.core.kernels import (
    finish_planner_map,
    first_bad_look,
    fold_looked_cells,
    look_factors,
    release_spread8,
    spread8,
)
from autonomy.core.observations import Observations
from autonomy.core.prediction import (
    evidence_kernel,
    predict_clipped,
    predict_spreads,
    step_kernel,
    transition_kernel,
)
from autonomy.errors import MapError, ObservationError
from protocol.search import SearchConfig

#: ``last_visit_step`` of a cell that was never looked at
NEVER = np.iinfo(np.int64).min // 2


class CIM:
    """Cognitive information map (§3) of one UAV (or of a team sharing every observation).

    Attributes (arrays ``(nx, ny)``): ``p`` target-existence probability (eq. 7, 24);
    ``chi`` uncertainty (eq. 1, starts at 1); ``s_a``, ``s_r`` attractant and repulsion
    pheromones (eqs. 4-5); ``last_visit_step`` last step with a look (``NEVER`` if none);
    ``visits`` cumulative looks (``N_p``, eq. 3). ``step`` is the current decision step,
    ``confirmations`` every confirmation so far.

    With ``cfg.belief == "targets"`` ``p`` is derived from ``belief``
    (:class:`~autonomy.core.belief.TargetBelief`, one component per reported target in
    ``spreads`` (K, nx, ny), plus the background ``prior_p``, or ``cfg.prior_background_p``
    when spreads are given) and ``track_q`` (M, nx, ny) holds the M confirmed targets'
    position beliefs (:meth:`confirmed`).
    """

    def __init__(
        self,
        shape: tuple[int, int],
        cfg: SearchConfig,
        *,
        cell_m: float,
        step_s: float,
        prior_p: NDArray | None = None,
        spreads: NDArray | None = None,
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
        #: the operator's search area (nx, ny) bool once one is applied (:meth:`apply_area`):
        #: the map is kept to it; ``plan_mask`` is what plans keep to (the same, or an area
        #: still to take effect, so the UAVs fly into it before it does: :meth:`plan_within`)
        self.area_mask: NDArray[np.bool_] | None = None
        self.plan_mask: NDArray[np.bool_] | None = None
        if prior_p is None:
            p = np.full(self.shape, cfg.prior_background_p, dtype=np.float64)
        else:
            p = np.array(prior_p, dtype=np.float64)
            if p.shape != self.shape:
                raise MapError(f"prior_p has shape {p.shape}, expected {self.shape}")
            if not np.all(np.isfinite(p)) or np.any(p < 0) or np.any(p > 1):
                raise MapError("prior_p must be finite probabilities in [0, 1]")
        self._p: NDArray[np.float64] | None = None
        self.belief: TargetBelief | None = None
        self.track_q = np.zeros((0, nx, ny), dtype=np.float64)
        self._tracks: list[Track] = []
        if cfg.belief == "targets":
            if spreads is not None:
                sp = np.asarray(spreads, dtype=np.float64)
                if sp.ndim != 3 or sp.shape[1:] != self.shape:
                    raise MapError(f"spreads have shape {sp.shape}, expected (K, {nx}, {ny})")
                lam = np.full(self.shape, cfg.prior_background_p, dtype=np.float64)
                self.belief = TargetBelief.from_spreads(sp, lam)
            else:
                self.belief = TargetBelief(np.zeros((0, nx, ny)), np.zeros(0), p.copy())
            p = self.belief.p_map()
        self.p = np.clip(p, cfg.p_min, cfg.p_max)
        # targets belief: the evidence for confirmation, eq. 7 per cell with no hand-over
        # on detection (a copy of p on the cells belief, unused)
        self.ev = self.p.copy()
        self.chi = np.ones(self.shape, dtype=np.float64)
        # Start the attractant at the steady state of a never-visited interior cell,
        # (1 - E_a) d_a / E_a, so the first steps see no start-up transient.
        e_a = cfg.attract_evaporation
        s0 = (1.0 - e_a) * cfg.attract_release / e_a if e_a > 0 else 0.0
        self.s_a = np.full(self.shape, s0, dtype=np.float64)
        self.s_r = np.zeros(self.shape, dtype=np.float64)
        self.last_visit_step = np.full(self.shape, NEVER, dtype=np.int64)
        self.visits = np.zeros(self.shape, dtype=np.int64)
        # UAVs (bit mask) with a detection at the cell, and the step of the last one
        self.det_uavs = np.zeros(self.shape, dtype=np.int64)
        self.det_step = np.full(self.shape, NEVER, dtype=np.int64)
        self.confirmations: list[Confirmation] = []
        self.pred_every_steps = max(1, int(round(cfg.prediction_interval_s / self.step_s)))
        self.kernel: NDArray[np.float64] | None = None
        if cfg.use_prediction:
            if cfg.prediction_every_step:
                self.pred_every_steps = 1
                self.kernel = step_kernel(self.cell_m, self.step_s, cfg)
            else:
                self.kernel = transition_kernel(
                    self.cell_m, cfg.target_speed_mps, self.pred_every_steps * self.step_s, cfg
                )
        self.ev_kernel: NDArray[np.float64] | None = None
        if self.kernel is not None and self.belief is not None:
            self.ev_kernel = evidence_kernel(self.cell_m, self.step_s * self.pred_every_steps,
                                             cfg)
        self._pending: list[Observations] = []
        self._smooth_cache: dict[float, tuple[bytes, NDArray[np.float64]]] = {}
        self._base: dict[str, object] | None = None
        self._returned: set[tuple[int, int]] = set()
        self._complete = False  # observe(complete=True) was called this step

    # -- observations -----------------------------------------------------------------------

    def _check(self, obs: Observations) -> None:
        if not isinstance(obs, Observations):
            raise ObservationError(f"expected Observations, got {type(obs).__name__}")
        if len(obs) == 0:
            return
        nx, ny = self.shape
        bad, i = first_bad_look(obs.step, obs.ix, obs.iy, self.step, nx, ny)  # compiled
        if bad == 1:
            got = sorted(set(obs.step[obs.step != self.step].tolist()))[:5]
            raise ObservationError(f"observations stamped {got} given to a map at step {self.step}")
        if bad == 2:
            raise ObservationError(
                f"observation cell ({obs.ix[i]}, {obs.iy[i]}) outside the {nx}x{ny} grid"
            )

    _STEP_STATE = ("p", "ev", "chi", "s_r", "last_visit_step", "visits", "det_uavs", "det_step",
                   "track_q")

    def _snapshot(self) -> dict[str, object]:
        snap: dict[str, object] = {n: getattr(self, n).copy() for n in self._STEP_STATE}
        snap["belief"] = None if self.belief is None else self.belief.copy()
        snap["tracks"] = list(self._tracks)
        snap["n_conf"] = len(self.confirmations)
        return snap

    def _restore(self, snap: dict[str, object]) -> None:
        for n in self._STEP_STATE:
            setattr(self, n, snap[n].copy())  # type: ignore[attr-defined]
        b = snap["belief"]
        self.belief = None if b is None else b.copy()  # type: ignore[attr-defined]
        self._tracks = list(snap["tracks"])  # type: ignore[call-overload]
        del self.confirmations[int(snap["n_conf"]) :]  # type: ignore[call-overload]

    def observe(self, obs: Observations, *, complete: bool = False) -> list[Confirmation]:
        """Fold in observations stamped ``self.step`` (eq. 7 Bayes, eq. 1, pheromone release).

        Returns the new confirmations (sorted by cell). Raises :class:`ObservationError`
        (and changes nothing) on a wrong step stamp or a cell outside the grid.
        ``complete=True`` (the first call of a step only): these are all of the step's
        looks, so no copy of the step's start state is kept for later calls; a later call
        in the same step then raises :class:`ObservationError`. The map is the same.
        """
        self._check(obs)
        if self._complete:
            raise ObservationError(f"step {self.step}'s looks were all given already")
        if len(obs) == 0:
            return []
        if complete and self._pending:
            raise ObservationError("complete=True after other looks of the same step")
        if complete:
            self._complete = True
        elif self._base is None:
            self._base = self._snapshot()
        else:
            self._restore(self._base)
        self._pending.append(obs)
        allobs = Observations.concat(self._pending).canonical()
        confs = self._apply(allobs)
        self.confirmations.extend(confs)
        new = [c for c in confs if (c.ix, c.iy) not in self._returned]
        self._returned.update((c.ix, c.iy) for c in new)
        return new

    def _apply(self, obs: Observations) -> list[Confirmation]:
        """Fold the step's canonical looks in; only the looked-at cells change (but for the
        belief's spreads, which are renormalised). Looks of the sensor model (no ``lr``) go
        through compiled loops (:func:`autonomy.core.kernels.look_factors`,
        :func:`~autonomy.core.kernels.fold_looked_cells`), the same arithmetic as the numpy
        forms that fold looks with their own ratios (``tests/autonomy/core/test_cim*.py``
        compares the two to the bit)."""
        cfg = self.cfg
        for name in ("chi", "s_r", "last_visit_step", "visits", "det_uavs", "det_step"):
            if not getattr(self, name).flags.c_contiguous:  # the flat views below write through
                setattr(self, name, np.ascontiguousarray(getattr(self, name)))
        cells = LookedCells.of(obs, self.shape)
        at = cells.flat
        model = obs.lr is None
        consts = model_constants(cfg.p_d, cfg.p_f)
        if self.belief is not None:
            # eq. 7 per component (autonomy.core.belief): f = product of the looks' ratios
            # (ratios clipped to e^+-30: p_d = 1 or p_f = 0 would make f 0 or infinite)
            if model:
                f = look_factors(cells.inv, obs.detected, at.shape[0], consts[0], consts[1])
            else:
                f = np.exp(cells.sums(np.clip(log_lr(obs, cfg), -30.0, 30.0)))
            self.belief.observe_cells(at, f)
            if self.track_q.shape[0]:
                # a confirmed target is in the area for sure: q' = q f / sum(q f)
                qf = self.track_q.copy()
                qf.reshape(qf.shape[0], -1)[:, at] *= f
                self.track_q = qf / qf.sum(axis=(1, 2), keepdims=True)
        n_look = cells.n_look
        prior = self.p if self.belief is None else self.ev  # the map eq. 7 applies to
        if model:
            # eq. 7 (on a new array, as bayes_cells makes), eq. 1, eq. 5's release, the
            # visits: one pass over the looked-at cells
            bayes = prior.copy()
            fold_looked_cells(at, n_look, cells.n_det, bayes.reshape(-1), self.chi.reshape(-1),
                              self.s_r.reshape(-1), self.last_visit_step.reshape(-1),
                              self.visits.reshape(-1), self.step, *consts[2:], cfg.p_min,
                              cfg.p_max, cfg.mu, cfg.repulse_release)
        else:
            bayes = bayes_cells(cfg, prior, obs, cells)
            # eq. 1
            self.chi.reshape(-1)[at] *= cfg.mu ** n_look.astype(np.float64)
            # eq. 5 release term n_xy d_r; eqs. 2-3 bookkeeping
            self.s_r.reshape(-1)[at] += n_look * cfg.repulse_release
            self.last_visit_step.reshape(-1)[at] = self.step
            self.visits.reshape(-1)[at] += n_look
        if self.belief is None:
            self.p = bayes
        else:
            self.ev = bayes
        det_uav = obs.uav[obs.detected]
        if det_uav.size == 0:  # nothing detected: nothing to confirm or hand over
            if self.belief is not None:
                self._p = None  # derived again when next read
            return []
        flat = at[cells.inv]  # each look's cell
        bits = np.left_shift(np.int64(1), np.clip(det_uav, 0, 62))
        np.bitwise_or.at(self.det_uavs.reshape(-1), flat[obs.detected], bits)
        self.det_step.reshape(-1)[flat[obs.detected]] = self.step
        det = at[cells.n_det > 0]  # the detected cells, in C order
        if self.belief is None:
            return self._confirm_cells(det)
        return self._confirm_targets(det)

    def _confirm_cells(self, det: NDArray[np.int64]) -> list[Confirmation]:
        """Confirmation and hand-over on the ``cells`` belief (module docstring); ``det``
        the flat ids of the step's detected cells, in C order."""
        cfg = self.cfg
        confs: list[Confirmation] = []
        p = self.p.reshape(-1)
        hit = det[p[det] >= cfg.confirm_p]
        for ix, iy in zip(*np.unravel_index(hit, self.shape), strict=True):
            uavs = uavs_near(self.det_uavs, self.det_step, self.step, int(ix), int(iy))
            confs.append(Confirmation(self.step, int(ix), int(iy), float(self.p[ix, iy]),
                                      uavs=uavs))
        if confs:
            p[hit] = np.clip(cfg.handover_p, cfg.p_min, cfg.p_max)
        if cfg.handover_on_detection:
            # A detection in a cell that holds a target finds it (the sensor model), so
            # whether true or false the cell holds no *unfound* target afterwards.
            p[det] = np.clip(np.minimum(p[det], cfg.handover_p), cfg.p_min, cfg.p_max)
        return confs

    def _confirm_targets(self, det: NDArray[np.int64]) -> list[Confirmation]:
        """Confirmation on the ``targets`` belief (module docstring): a detected cell (``det``,
        flat ids in C order) whose
        evidence ``ev`` (eq. 7 per cell, every detection kept) reaches ``confirm_p``, so a
        second look (one detection of a prior cell gives ~0.07). Inside a confirmed
        target's track (``track_q >= track_gate``) it is that target seen again; otherwise a
        new target, whose track starts in the cell. The belief hands a confirmed target over
        (the whole spread of each component goes down by the probability that it was the
        one found) and, with ``handover_on_detection``, every other detected cell too (the
        cell's mass goes: its target, if any, was found there)."""
        cfg = self.cfg
        b = self.belief
        assert b is not None
        confs: list[Confirmation] = []
        is_hit = self.ev.reshape(-1)[det] >= cfg.confirm_p
        for ix, iy in zip(*np.unravel_index(det[is_hit], self.shape), strict=True):
            ix, iy = int(ix), int(iy)
            post = float(self.ev[ix, iy])
            uavs = uavs_near(self.det_uavs, self.det_step, self.step, ix, iy)
            t = int(np.argmax(self.track_q[:, ix, iy])) if self._tracks else -1
            if t >= 0 and self.track_q[t, ix, iy] >= cfg.track_gate:
                tr = self._tracks[t]
                self._tracks[t] = Track(tr.conf, self.step, tr.sightings + 1,
                                        tuple(sorted(set(tr.uavs) | set(uavs))))
                q = np.zeros(self.shape)
                q[ix, iy] = 1.0
                self.track_q[t] = q
            else:
                c = Confirmation(self.step, ix, iy, post, id=len(self._tracks), uavs=uavs)
                confs.append(c)
                self._tracks.append(Track(c, self.step, 1, uavs))
                q = np.zeros((1, *self.shape))
                q[0, ix, iy] = 1.0
                self.track_q = np.concatenate([self.track_q, q], axis=0)
            b.hand_over(ix, iy)
            self.ev[ix, iy] = np.clip(cfg.handover_p, cfg.p_min, cfg.p_max)
        if cfg.handover_on_detection:
            for ix, iy in zip(*np.unravel_index(det[~is_hit], self.shape), strict=True):
                b.hand_over(int(ix), int(iy), found=False)
        self._p = None  # derived again when next read
        return confs

    @property
    def p(self) -> NDArray[np.float64]:
        """The probability map the planner reads (nx, ny). On the ``cells`` belief it is the
        map itself; on the ``targets`` belief it is :meth:`planner_map`, derived when first
        read after the step's looks, its advance or an area changed the belief (which end
        by marking it stale), so a map nobody reads is never computed; the values are those
        of deriving it at once."""
        return self.derive()

    @p.setter
    def p(self, value: NDArray[np.float64]) -> None:
        self._p = value

    def derive(self) -> NDArray[np.float64]:
        """``p``, derived now if it is stale (e.g. before timing the decisions that read it)."""
        if self._p is None:
            self._p = self.planner_map()
        return self._p

    def planner_map(self) -> NDArray[np.float64]:
        """The planner's map on the ``targets`` belief: the belief's sum map, and at a cell
        with promising unconfirmed evidence (``ev >= revisit_p`` after a recent detection)
        at least that evidence, so that the planner comes back for the confirming look."""
        cfg = self.cfg
        assert self.belief is not None
        if not cfg.handover_on_detection:
            return self.belief.p_map(cfg.p_min, cfg.p_max)
        # the belief's clipped sum map, raised to ev where ev >= revisit_p and det_step >=
        # step - SIGHTING_STEPS, in one compiled pass
        return finish_planner_map(self.belief.weighted_spreads(), self.belief.lam, cfg.p_min,
                                  cfg.p_max, self.ev, self.det_step, cfg.revisit_p,
                                  self.step - SIGHTING_STEPS)

    def confirmed(self) -> list[TargetEstimate]:
        """The confirmed targets as now believed (``targets`` belief; empty on ``cells``):
        each track's mean and spread over the cell centres."""
        return [estimate(tr, q, self.cell_m) for tr, q in zip(self._tracks, self.track_q,
                                                               strict=True)]

    # -- the search area --------------------------------------------------------------------

    def _area_mask(self, mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """``mask`` (nx, ny) as a bool array, checked: the map's shape, and at least one
        state a UAV can keep flying in (``grid.viable_states``); raises :class:`MapError`."""
        m = np.asarray(mask, dtype=bool)
        if m.shape != self.shape:
            raise MapError(f"area mask of shape {m.shape} for a {self.shape} map")
        if not grid.viable_states(self.shape, m).any():
            raise MapError("the area has no cells a UAV can keep flying over")
        return m

    def plan_within(self, mask: NDArray[np.bool_] | None) -> None:
        """Plans keep to ``mask`` (nx, ny) from now on (None: the whole grid); the map is
        unchanged. Set before :meth:`apply_area` so the UAVs are inside when it takes
        effect."""
        self.plan_mask = None if mask is None else self._area_mask(mask)

    def apply_area(self, mask: NDArray[np.bool_] | None) -> None:
        """Keep the map and its plans to the search area ``mask`` (nx, ny) from now on (None:
        back to the whole grid).

        The belief is renormalised to the area (each reported target taken to be in it)
        and, after every later step, what the prediction moved out of the area leaves with
        its share of the weight (:meth:`~autonomy.core.belief.TargetBelief.restrict`); on
        the ``cells`` belief ``p`` is ``p_min`` outside. Uncertainty, the attractant and
        the confirmation evidence are 0 (``p_min``) outside: nothing there is worth a look.
        Plans keep to the area's viability kernel (``grid.viable_states(shape, mask)``).
        Every agent applies it at the same step the same way, so the maps stay
        bit-identical."""
        if mask is None:
            self.area_mask = self.plan_mask = None
            return
        m = self._area_mask(mask)
        m.setflags(write=False)
        self.area_mask = self.plan_mask = m
        self._restrict_to_area(m, renormalise=True)

    def _restrict_to_area(self, mask: NDArray[np.bool_], *, renormalise: bool) -> None:
        """Zero what lies outside ``mask`` (see :meth:`apply_area`); called by it and after
        each of the map's steps."""
        cfg = self.cfg
        out = ~mask
        self.chi[out] = 0.0
        self.s_a[out] = 0.0
        self.ev[out] = cfg.p_min
        if self.belief is not None:
            self.belief.restrict(mask, renormalise=renormalise)
            self._p = None  # derived again when next read
        else:
            self.p[out] = cfg.p_min

    # -- time -------------------------------------------------------------------------------

    def advance(self) -> None:
        """End the step: pheromone release/propagation/evaporation (eqs. 2-6); motion
        prediction (eqs. 19-24) if ``cfg.use_prediction`` and due; ``step += 1``."""
        cfg = self.cfg
        # eq. 2's release where a cell was not looked at for revisit_steps, then eqs. 4-5
        self.s_a = release_spread8(self.s_a, self.last_visit_step, self.step, cfg.revisit_steps,
                                   cfg.attract_release, cfg.attract_propagation,
                                   cfg.attract_evaporation)
        self.s_r = self._spread(self.s_r, cfg.repulse_propagation, cfg.repulse_evaporation)
        if self.kernel is not None and (self.step + 1) % self.pred_every_steps == 0:
            if self.belief is None:
                self.p = predict_clipped(self.p, self.kernel, cfg.p_min, cfg.p_max)
            else:
                self.belief.predict(self.kernel)
                if self.ev_kernel is not None:
                    self.ev = predict_clipped(self.ev, self.ev_kernel, cfg.p_min, cfg.p_max)
                if self.track_q.shape[0]:
                    self.track_q = predict_spreads(self.track_q, self.kernel)
        self.step += 1
        if self.area_mask is not None:
            self._restrict_to_area(self.area_mask, renormalise=False)
        elif self.belief is not None:
            self._p = None  # derived again when next read
        self._pending = []
        self._base = None
        self._returned = set()
        self._complete = False

    @staticmethod
    def _spread(s: NDArray[np.float64], g: float, e: float) -> NDArray[np.float64]:
        """Eqs. 4-5 after release: ``(1 - E) [(1 - G) s + G/8 sum_neighbours s]`` (zero
        beyond the edges; compiled, :func:`autonomy.core.kernels.spread8`)."""
        return spread8(s, g, e)

    # -- derived maps -----------------------------------------------------------------------

    def relative_mass(self, sigma_cells: float) -> NDArray[np.float64]:
        """``p`` smoothed with a Gaussian of ``sigma_cells`` (reflecting edges), divided by
        the map's mean: > 1 where more target mass than average lies within ~sigma.

        The planner's terminal value (see :mod:`autonomy.core.planner`). Cached until ``p``
        changes (the cache keeps ``p``'s bytes and compares them whole); read-only.
        """
        key = float(sigma_cells)
        tag = self.p.tobytes()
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
        """An independent copy (the arrays and the belief copied; the kernel is shared)."""
        out = CIM.__new__(CIM)
        out.__dict__.update(self.__dict__)
        for name in ("ev", "chi", "s_a", "s_r", "last_visit_step", "visits", "det_uavs",
                     "det_step", "track_q"):
            setattr(out, name, getattr(self, name).copy())
        out._p = None if self._p is None else self._p.copy()  # a stale p stays to derive
        out.belief = None if self.belief is None else self.belief.copy()
        out._tracks = list(self._tracks)
        out.confirmations = list(self.confirmations)
        out._pending = list(self._pending)
        out._base = None if self._base is None else dict(self._base)
        out._returned = set(self._returned)
        out._smooth_cache = dict(self._smooth_cache)
        return out

    def digest(self) -> str:
        """SHA-256 of the map state (step, every array, the belief and the confirmed
        targets' tracks), for cross-agent divergence checks."""
        h = hashlib.sha256()
        h.update(np.array([self.step, *self.shape], dtype=np.int64).tobytes())
        for a in (self.p, self.chi, self.s_a, self.s_r, self.last_visit_step, self.visits):
            h.update(np.ascontiguousarray(a).tobytes())
        if self.belief is not None:
            for a in (self.belief.q, self.belief.w, self.belief.lam, self.ev, self.track_q):
                h.update(np.ascontiguousarray(a).tobytes())
            h.update(repr([(t.conf, t.last_seen_step, t.sightings, t.uavs)
                           for t in self._tracks]).encode())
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
