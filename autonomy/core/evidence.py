"""Eq. 7 cell by cell, and who saw a cell: the pieces of the CIM's Bayes update that work
on plain arrays (the ``cells`` belief's map and the ``targets`` belief's confirmation
evidence both use them). Pure numpy; maps ``(nx, ny)``, looks ``(K,)``."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from autonomy.core.confirmed import SIGHTING_STEPS
from autonomy.core.observations import Observations
from protocol.search import SearchConfig


def log_lr(obs: Observations, cfg: SearchConfig) -> NDArray[np.float64]:
    """Each look's log likelihood ratio (K,): the reading's own, or the sensor model's
    (``log(p_d / p_f)`` for a detection, ``log((1 - p_d) / (1 - p_f))`` for a miss)."""
    with np.errstate(divide="ignore"):
        model = np.where(obs.detected, np.log(cfg.p_d) - np.log(cfg.p_f),
                         np.log1p(-cfg.p_d) - np.log1p(-cfg.p_f))
    if obs.lr is None:
        return model
    return np.where(np.isnan(obs.lr), model, np.log(obs.lr))


def bayes_cells(cfg: SearchConfig, p: NDArray[np.float64], obs: Observations,
                flat: NDArray[np.int64], n_det: NDArray[np.int64], n_look: NDArray[np.int64],
                seen: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Eq. 7 per cell on ``p``: returns the posterior map (a copy), clamped to
    ``[p_min, p_max]``. ``flat`` (K,) the looks' flat cell ids; ``n_det``, ``n_look`` (nx,
    ny) the counts per cell; ``seen`` = ``n_look > 0``."""
    nx, ny = p.shape
    n_miss = n_look - n_det
    d = n_det[seen].astype(np.float64)
    m = n_miss[seen].astype(np.float64)
    p = p.copy()
    p0 = p[seen]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if obs.lr is None or np.all(np.isnan(obs.lr)):
            # eq. 7 applied d + m times: posterior odds = prior odds * L1 / L0
            log_l1 = d * np.log(cfg.p_d) + m * np.log1p(-cfg.p_d)
            log_l0 = d * np.log(cfg.p_f) + m * np.log1p(-cfg.p_f)
        else:
            # eq. 7 with each look's own likelihood ratio (a reading's confidence):
            # posterior odds = prior odds * prod(lr); NaN looks use the sensor model
            log_l1 = np.bincount(flat, weights=log_lr(obs, cfg), minlength=nx * ny
                                 ).reshape(p.shape)[seen]
            log_l0 = np.zeros_like(log_l1)
        ratio = np.exp(log_l0 - log_l1) * ((1.0 - p0) / p0)
        post = 1.0 / (1.0 + ratio)
    post = np.where(np.isnan(post), p0, post)  # contradictory evidence with p_d=1, p_f=0
    p[seen] = np.clip(post, cfg.p_min, cfg.p_max)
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
