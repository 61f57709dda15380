"""Eq. 7 cell by cell, and who saw a cell: the pieces of the CIM's Bayes update that work
on plain arrays (the ``cells`` belief's map and the ``targets`` belief's confirmation
evidence both use them). Maps ``(nx, ny)``, looks ``(K,)``, and a step's looked-at cells
``(C,)`` (:class:`LookedCells`): the update touches those cells only. Numpy forms; the CIM
folds looks of the sensor model (no ``lr``) through their compiled equals
(:func:`autonomy.core.kernels.look_factors`, :func:`~autonomy.core.kernels.fold_looked_cells`)
with the constants below."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from autonomy.core.confirmed import SIGHTING_STEPS
from autonomy.core.kernels import looked_cells
from autonomy.core.observations import Observations
from protocol.search import SearchConfig


@lru_cache(maxsize=16)
def model_constants(p_d: float, p_f: float) -> tuple[float, float, float, float, float, float]:
    """The sensor model's logs as :func:`log_lr` and :func:`bayes_cells` compute them:
    ``(log(p_d) - log(p_f), log1p(-p_d) - log1p(-p_f), log(p_d), log1p(-p_d), log(p_f),
    log1p(-p_f))`` (-inf where a probability is 0 or 1)."""
    with np.errstate(divide="ignore"):
        ld, lmd = np.log(p_d), np.log1p(-p_d)
        lf, lmf = np.log(p_f), np.log1p(-p_f)
        return (float(ld - lf), float(lmd - lmf), float(ld), float(lmd), float(lf), float(lmf))


def log_lr(obs: Observations, cfg: SearchConfig) -> NDArray[np.float64]:
    """Each look's log likelihood ratio (K,): the reading's own, or the sensor model's
    (``log(p_d / p_f)`` for a detection, ``log((1 - p_d) / (1 - p_f))`` for a miss)."""
    with np.errstate(divide="ignore"):
        model = np.where(obs.detected, np.log(cfg.p_d) - np.log(cfg.p_f),
                         np.log1p(-cfg.p_d) - np.log1p(-cfg.p_f))
    if obs.lr is None:
        return model
    return np.where(np.isnan(obs.lr), model, np.log(obs.lr))


@dataclass(frozen=True)
class LookedCells:
    """The cells a step's looks fall in, in C order of the grid (the order of a boolean
    mask's cells): ``flat`` (C,) their flat ids ``ix * ny + iy``, sorted and distinct;
    ``n_look``, ``n_det`` (C,) int64 the looks and detections at each; ``inv`` (K,) each
    look's index into ``flat``."""

    flat: NDArray[np.int64]
    n_look: NDArray[np.int64]
    n_det: NDArray[np.int64]
    inv: NDArray[np.int64]

    @classmethod
    def of(cls, obs: Observations, shape: tuple[int, int]) -> LookedCells:
        flat, n_look, n_det, inv = looked_cells(obs.ix * int(shape[1]) + obs.iy, obs.detected)
        return cls(flat, n_look, n_det, inv)

    def sums(self, w: NDArray[np.float64]) -> NDArray[np.float64]:
        """Per cell (C,), the sum of the looks' ``w`` (K,), added in the looks' order from 0."""
        return np.bincount(self.inv, weights=w, minlength=self.flat.shape[0]).astype(
            np.float64, copy=False)


def bayes_cells(cfg: SearchConfig, p: NDArray[np.float64], obs: Observations,
                cells: LookedCells) -> NDArray[np.float64]:
    """Eq. 7 per cell on ``p`` (nx, ny): returns the posterior map (a copy; only ``cells``
    change), clamped to ``[p_min, p_max]``."""
    d = cells.n_det.astype(np.float64)
    m = (cells.n_look - cells.n_det).astype(np.float64)
    p = p.copy()
    at = p.reshape(-1)
    p0 = at[cells.flat]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if obs.lr is None or np.all(np.isnan(obs.lr)):
            # eq. 7 applied d + m times: posterior odds = prior odds * L1 / L0
            log_l1 = d * np.log(cfg.p_d) + m * np.log1p(-cfg.p_d)
            log_l0 = d * np.log(cfg.p_f) + m * np.log1p(-cfg.p_f)
        else:
            # eq. 7 with each look's own likelihood ratio (a reading's confidence):
            # posterior odds = prior odds * prod(lr); NaN looks use the sensor model
            log_l1 = cells.sums(log_lr(obs, cfg))
            log_l0 = np.zeros_like(log_l1)
        ratio = np.exp(log_l0 - log_l1) * ((1.0 - p0) / p0)
        post = 1.0 / (1.0 + ratio)
    post = np.where(np.isnan(post), p0, post)  # contradictory evidence with p_d=1, p_f=0
    at[cells.flat] = np.clip(post, cfg.p_min, cfg.p_max)
    return p


def uavs_near(det_uavs: NDArray[np.int64], det_step: NDArray[np.int64], step: int,
              ix: int, iy: int) -> tuple[int, ...]:
    """The UAVs (from the bit masks ``det_uavs``) with a detection within one cell of
    ``(ix, iy)`` in the last ``SIGHTING_STEPS`` steps (``det_step``: each cell's last)."""
    nx, ny = det_uavs.shape
    win = (slice(max(0, ix - 1), min(nx, ix + 2)), slice(max(0, iy - 1), min(ny, iy + 2)))
    recent = det_step[win] >= step - SIGHTING_STEPS
    mask = int(np.bitwise_or.reduce(det_uavs[win][recent])) if recent.any() else 0
    return tuple(u for u in range(63) if mask >> u & 1)
