"""A belief that keeps track of each reported target: one component per target, plus a
background for targets the report did not name. Pure numpy; shapes ``(nx, ny)``.

Why. The CIM of §3 keeps one probability per cell and applies eq. 7 cell by cell, so a
detection takes away only its own cell's mass (most of a found target's spread of
probability stays in the map as phantom mass) and a miss deletes mass without
renormalising the rest of that target's spread (a half-searched spread is undervalued by
about ``1 / (1 - the fraction searched)``). Here each reported target ``j`` has

* a spread ``q_j`` over the cells (sums to 1): where it is if it is still to be found;
* a weight ``w_j`` in [0, 1]: the probability that it is in the area and not found yet;

and the targets nobody reported are a background ``lam`` per cell (the probability that
an unreported, unfound target is in the cell; small). The planner keeps seeing one map,
the sum of the components (``p = sum_j w_j q_j + lam``, clipped to ``[p_min, p_max]``):
eqs. 26-29 of the paper read it as they read eq. 7's map.

Eq. 7, per component. A step's looks at cell ``x`` multiply the odds that a target is
there by ``f(x)``, the product of the looks' likelihood ratios (``(1 - p_d)/(1 - p_f)``
per miss, ``p_d / p_f`` or the reading's own ratio per detection; 1 where nobody looked).
For one target with states "at y" (prior ``w q(y)``) and "not in the area or found"
(``1 - w``), the looks' likelihood, divided by its value for an empty cell, is ``f(y)``
at ``y`` and 1 otherwise, so Bayes gives::

    Z   = 1 + w * sum_y q(y) (f(y) - 1)
    w'  = w * (1 + sum_y q(y) (f(y) - 1)) / Z            (eq. 7 for the target's weight)
    q'  = q * f / sum_y q(y) f(y)                        (eq. 7 for its spread)

A miss (``f < 1``) lowers ``w`` and moves the spread's mass off the looked-at cells
**and renormalises the rest**; a detection (``f > 1``) raises ``w`` and pulls the spread
in. Each component is updated as if it were the only target (the usual independent-
components approximation; targets rarely share a cell). The background is updated cell
by cell exactly as eq. 7 updates the CIM: ``lam' = lam f / (1 + lam (f - 1))``.

Hand-over of a confirmed target (replaces the per-cell hand-over of :mod:`autonomy.core.cim`).
When the swarm confirms a target at ``x``, it is target ``j`` with probability
``r_j = pi_j / (sum_k pi_k + lam(x))`` (``pi_j = w_j q_j(x)``), or an unreported one with
``r_0 = lam(x) / (...)``. If it is ``j``, target ``j`` is found: its whole weight goes.
If not, ``j`` is not at ``x``: eq. 7 with a certain miss at ``x``. So::

    w_j <- (1 - r_j) * w_j (1 - q_j(x)) / (1 - pi_j),   q_j <- q_j without x, renormalised
    lam(x) <- lam(x) (1 - r_0)

The component that explains the confirmation loses its whole spread, in proportion to
how surely it is the one found, not just the confirmed cell's mass.

Prediction (eqs. 19-24): each spread, and the background, is convolved with the CIM's
transition kernel (:meth:`TargetBelief.predict`; by default on every step, with the
one-step kernel :func:`autonomy.core.prediction.step_kernel`).

Determinism: every update is a fixed sequence of numpy operations and compiled loops
(:mod:`autonomy.core.kernels`, each the same bits as its numpy form) on the whole arrays,
with no dependence on arrival order (``f`` is built from a step's canonical looks), so
agents that fold the same looks hold bit-identical beliefs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autonomy.core.kernels import finish_planner_map, fold_spreads, looked_factors
from autonomy.core.prediction import predict_clipped, predict_spreads
from autonomy.errors import MapError


@dataclass
class TargetBelief:
    """The per-target belief (see the module docstring).

    ``q`` (K, nx, ny): the spreads, each summing to 1; ``w`` (K,): the weights;
    ``lam`` (nx, ny): the background, a probability per cell.
    """

    q: NDArray[np.float64]
    w: NDArray[np.float64]
    lam: NDArray[np.float64]

    def __post_init__(self) -> None:
        q = np.asarray(self.q, dtype=np.float64)
        w = np.asarray(self.w, dtype=np.float64)
        lam = np.asarray(self.lam, dtype=np.float64)
        if q.ndim != 3 or w.shape != (q.shape[0],) or lam.shape != q.shape[1:]:
            raise MapError(f"belief shapes q {q.shape}, w {w.shape}, lam {lam.shape} differ")
        if not (np.all(np.isfinite(q)) and np.all(q >= 0) and np.all(np.isfinite(lam))
                and np.all((lam >= 0) & (lam <= 1)) and np.all((w >= 0) & (w <= 1))):
            raise MapError("belief values must be finite, q >= 0, w and lam in [0, 1]")
        sums = q.sum(axis=(1, 2))
        if q.shape[0] and not np.allclose(sums, 1.0, atol=1e-9):
            raise MapError(f"each spread must sum to 1, got {sums}")
        self.q, self.w, self.lam = q, w, lam

    @classmethod
    def from_spreads(cls, spreads: NDArray[np.float64], background: NDArray[np.float64],
                     weights: NDArray[np.float64] | None = None) -> TargetBelief:
        """Spreads (K, nx, ny) normalised here (any positive mass), weights 1 unless given."""
        s = np.asarray(spreads, dtype=np.float64)
        tot = s.sum(axis=(1, 2), keepdims=True)
        if np.any(tot <= 0):
            raise MapError("a target's spread has no mass")
        w = np.ones(s.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
        return cls(s / tot, w, np.asarray(background, dtype=np.float64))

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.lam.shape[0]), int(self.lam.shape[1]))

    def copy(self) -> TargetBelief:
        """An independent copy (not re-validated: the arrays are already checked)."""
        out = object.__new__(TargetBelief)
        out.q, out.w, out.lam = self.q.copy(), self.w.copy(), self.lam.copy()
        return out

    # ------------------------------------------------------------------ the planner's map
    def p_map(self, p_min: float = 0.0, p_max: float = 1.0) -> NDArray[np.float64]:
        """The one map the planner sees: ``sum_j w_j q_j + lam``, clipped (a new array)."""
        return finish_planner_map(self.weighted_spreads(), self.lam, p_min, p_max)

    def weighted_spreads(self) -> NDArray[np.float64]:
        """``sum_j w_j q_j`` (nx, ny), a new array: numpy's ``w @ q`` over the flat maps
        (its ``tensordot(w, q, axes=(0, 0))`` without the set-up); zeros with no target."""
        k = self.q.shape[0]
        if not k:
            return np.zeros(self.shape)
        return (self.w @ self.q.reshape(k, -1)).reshape(self.shape)

    def expected_unfound(self) -> float:
        """Expected number of targets still to be found (reported ones plus background,
        whose cells are taken as independent)."""
        return float(self.w.sum() + self.lam.sum())

    # ------------------------------------------------------------------ eq. 7
    def observe(self, f: NDArray[np.float64]) -> None:
        """Fold one step's looks: ``f`` (nx, ny) the product of the looks' likelihood ratios
        per cell (1 where nobody looked; > 0)."""
        f = np.asarray(f, dtype=np.float64)
        if f.shape != self.shape or not np.all(np.isfinite(f) & (f > 0)):
            raise MapError("likelihood factors must be finite, > 0 and of the map's shape")
        flat = np.flatnonzero(f != 1.0)
        self.observe_cells(flat, f.reshape(-1)[flat])

    def observe_cells(self, flat: NDArray[np.int64], f: NDArray[np.float64]) -> None:
        """:meth:`observe` given ``f`` at the looked-at cells only: ``flat`` (C,) their flat
        ids (``ix * ny + iy``, sorted, distinct), ``f`` (C,) finite and > 0 (1 elsewhere).
        The same arithmetic, so the same bits, as :meth:`observe` on the whole map."""
        ok, flat, f, g = looked_factors(np.asarray(flat), np.asarray(f, dtype=np.float64))
        if not ok:
            raise MapError("likelihood factors must be finite and > 0")
        # f = 1 (no look) leaves a cell's terms unchanged: those cells are left out above
        self.q = np.ascontiguousarray(self.q)  # folded in place: a belief owns its arrays
        self.lam = np.ascontiguousarray(self.lam)
        self.w = np.array(self.w, dtype=np.float64)
        q = self.q.reshape(self.q.shape[0], self.lam.size)
        qx = q[:, flat]  # (K, L)
        s = qx @ g  # (K,): sum_y q(y)(f(y)-1), numpy's (BLAS's) sum
        # w <- w (1 + s) / (1 + w s), clipped; q <- q f * (1 / (1 + s)); the background's
        # eq. 7 on each looked cell's own odds (compiled, in one pass)
        fold_spreads(q, self.w, self.lam.reshape(-1), flat, f, g, qx, s)

    # ------------------------------------------------------------------ found targets
    def responsibilities(self, ix: int, iy: int) -> NDArray[np.float64]:
        """``pi_j = w_j q_j(x)``: the probability that target j is at cell ``x``, (K,)."""
        return self.w * self.q[:, ix, iy]

    def hand_over(self, ix: int, iy: int, *, found: bool = True) -> NDArray[np.float64]:
        """A target was confirmed (found) at ``x``: take it out of the search (module
        docstring, *Hand-over*). Returns ``r`` (K + 1,): the probability that the found
        target was each reported target, and last the background.

        ``found=False``: a detection not confirmed; whatever target was at ``x`` is found
        now, so ``r`` is the unnormalised ``(pi, 1)``: only ``x``'s mass goes (the rest of
        each spread is unchanged) and the background there with it."""
        pi = self.responsibilities(ix, iy)
        lam_x = float(self.lam[ix, iy])
        tot = float(pi.sum()) + lam_x
        if not found:
            r = np.append(pi, 1.0)
        else:
            r = np.append(pi, lam_x) / tot if tot > 0 else np.zeros(pi.size + 1)
        if self.q.shape[0]:
            qx = self.q[:, ix, iy].copy()
            # not found: the target is not at x -> w (1 - q(x)) / (1 - w q(x)), q without x
            stay = self.w * (1.0 - qx) / np.maximum(1.0 - pi, 1e-300)
            self.w = np.clip((1.0 - r[:-1]) * stay, 0.0, 1.0)
            left = self.q.sum(axis=(1, 2)) - qx  # what is left of each spread without x
            ok = left > 0  # a spread all at x is kept: its weight is ~0 now
            if ok.all():  # the usual case, in place
                self.q[:, ix, iy] = 0.0
                self.q /= self.q.sum(axis=(1, 2))[:, None, None]
            elif ok.any():
                k = np.flatnonzero(ok)
                q = self.q[k]
                q[:, ix, iy] = 0.0
                self.q[k] = q / q.sum(axis=(1, 2))[:, None, None]
        self.lam[ix, iy] = lam_x * (1.0 - r[-1])
        return r

    # ------------------------------------------------------------------ the search area
    def restrict(self, mask: NDArray[np.bool_], *, renormalise: bool) -> None:
        """Keep the belief to the search area ``mask`` (nx, ny). ``renormalise`` (an area
        was just drawn): each spread is renormalised over the area with its weight kept --
        the target is taken to be in the area. Otherwise (after a prediction) the mass that
        moved out of the area leaves with its share of the weight:
        ``w_j <- w_j sum_area q_j``. A spread with no mass left in the area keeps weight 0
        and a uniform spread over it. The background outside is 0."""
        m = np.asarray(mask, dtype=bool)
        if self.q.shape[0]:
            q = self.q * m
            inside = q.sum(axis=(1, 2))
            ok = inside > 0
            self.w = np.where(ok, self.w if renormalise else self.w * inside, 0.0)
            q[ok] /= inside[ok][:, None, None]
            if not ok.all():
                q[~ok] = m / max(int(m.sum()), 1)
            self.q = q
        self.lam = self.lam * m

    # ------------------------------------------------------------------ eqs. 19-24
    def predict(self, kernel: NDArray[np.float64]) -> None:
        """One prediction of target motion (eq. 24): every spread and the background, with
        a 2-D or a separable 1-D kernel (:func:`autonomy.core.prediction.predict`); each
        spread renormalised (times the reciprocal of its sum), the background clipped to
        [0, 1] (:func:`autonomy.core.prediction.predict_spreads`,
        :func:`~autonomy.core.prediction.predict_clipped`)."""
        k = self.q.shape[0]
        out = np.empty((k + 1, *self.shape))  # the spreads and the background in one stack
        if k:
            predict_spreads(self.q, kernel, out=out[:k])
        predict_clipped(self.lam, kernel, 0.0, 1.0, out=out[k])
        self.q = out[:k]
        self.lam = out[k]


def likelihood_factors(shape: tuple[int, int], ix: NDArray[np.int64], iy: NDArray[np.int64],
                       log_lr: NDArray[np.float64]) -> NDArray[np.float64]:
    """``f`` (nx, ny) from looks (K,) at cells ``(ix, iy)`` with log likelihood ratios
    ``log_lr``: the product per cell, summed in log space in the looks' order (give them in
    canonical order for bit-identical maps)."""
    nx, ny = shape
    s = np.bincount(np.asarray(ix) * ny + np.asarray(iy), weights=np.asarray(log_lr),
                    minlength=nx * ny).reshape(shape)
    return np.exp(s)
