"""Performance index of §4.1-4.2 (eqs. 26-34), as array functions.

* **Environment search cost, eqs. 26-27.** ``z = H[p]`` (binary entropy in bits,
  0 at p in {0, 1}). Eq. 27's ``H[p(t_{n-1})] - H[p(t_n)]`` depends on the outcome of
  a look that has not happened yet, so the planner uses its *expectation* over the
  outcome ``b`` of eq. 7: ``J_e = H(p) - P(b=1) H(p+) - P(b=0) H(p-)`` with
  ``P(b=1) = p_d p + p_f (1-p)`` -- the mutual information between one look and the
  cell's state, always >= 0.
* **Target discovery, eq. 28.** ``J_t = (p_d - p_f) p + p_f``: the probability that a
  look at the cell reports a detection.
* **Pheromone cooperation, eq. 29.** ``J_c1 = s_a - s_r`` (eq. 6's net pheromone).
* **Competition force, eqs. 30-31.** UAV ``j`` pushes UAV ``i`` with
  ``F_ij = k exp(-alpha rho_ij) u_ij`` when **condition 1** (``rho_ij < R`` and ``j``
  inside ``i``'s forward sector ``[-theta, theta]``) and **condition 2** (heading
  difference within ``[-alpha_th, alpha_th]``) both hold, else 0. ``u_ij`` is the unit
  vector from ``j`` to ``i`` (eq. 30 writes the vector ``rho_ij``, which would vanish
  exactly at ``rho = 0`` where the paper asks for the *largest* force; the unit vector
  keeps the stated magnitude ``k exp(-alpha rho)``). At ``rho = 0`` (same cell) ``k`` is
  replaced by ``apf_k_collision`` and the direction is taken along the difference of
  the two heading vectors (they separate along it), or, if the headings are equal
  too, to ``i``'s right if ``i``'s id is the lower of the pair and to its left
  otherwise (``side`` = +1 / -1): two UAVs in the same state with the same map would
  otherwise make the same choice forever and never separate.
  ``rho`` is measured between cell centres in metres. ``F_i = sum_j F_ij`` (eq. 31).
* **Competition value, eq. 32.** ``J_c2 = exp(gamma_0 |F_i| cos(beta / 2))``, ``beta``
  in ``[0, pi]`` the angle between ``F_i`` and the direction of the candidate move;
  ``J_c2 = 1`` when no force acts, up to ``exp(gamma_0 |F_i|)`` for a move along it.
* **Competition term used by the planner.** Eq. 32 is >= 1 whenever a force acts, so in
  a *maximised* index it rewards staying inside a peer's field: two UAVs flying in
  the same cell collect ``exp(gamma_0 k cos(pi/4))`` per step by staying together, more
  than after separating, so co-located UAVs would circle together.
  :func:`competition_penalty` shifts eq. 32 by its largest value at the same state,
  ``J_c2 - exp(gamma_0 |F_i|)`` in ``[1 - exp(gamma_0 |F_i|), 0]``: the same ranking of
  the moves at a state (a move along the force is best), but 0 without a force, so being
  near a peer is never rewarded.
* **Weighted sum, eqs. 33-34.** ``J = lambda_1 J_e + lambda_2 J_t + lambda_3 (alpha J_c1 +
  (1 - alpha) J_c2)``. :func:`cell_gain_maps` precomputes the cell terms for the planner.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from autonomy.core.grid import DIRS
from protocol.search import SearchConfig


def entropy_bits(p: NDArray | float) -> NDArray[np.float64]:
    """Eq. 26: binary entropy ``H[p]`` in bits, defined as 0 at ``p`` = 0 or 1."""
    p = np.asarray(p, dtype=np.float64)
    q = 1.0 - p
    if p.size and p.min() > 0.0 and p.max() < 1.0:  # no 0 or 1: the same values, no guards
        return -(p * np.log2(p) + q * np.log2(q))
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -(np.where(p > 0, p * np.log2(p), 0.0) + np.where(q > 0, q * np.log2(q), 0.0))
    return np.where((p <= 0) | (p >= 1), 0.0, h)


def posteriors(p: NDArray | float, p_d: float, p_f: float) -> tuple[NDArray, NDArray, NDArray]:
    """Eq. 7 for both outcomes: ``(P(b=1), p after a detection, p after a miss)``."""
    p = np.asarray(p, dtype=np.float64)
    p_det = p_d * p + p_f * (1.0 - p)
    p_miss = 1.0 - p_det
    if p_det.size and p_det.min() > 0.0 and p_miss.min() > 0.0:  # the same, no guards
        return p_det, p_d * p / p_det, (1.0 - p_d) * p / p_miss
    with np.errstate(divide="ignore", invalid="ignore"):
        post1 = np.where(p_det > 0, p_d * p / p_det, p)
        post0 = np.where(p_miss > 0, (1.0 - p_d) * p / p_miss, p)
    return p_det, post1, post0


def expected_entropy_reduction(p: NDArray | float, p_d: float, p_f: float) -> NDArray:
    """Eqs. 26-27 in expectation: ``H(p) - E_b[H(p | b)]`` in bits (mutual information)."""
    p_det, post1, post0 = posteriors(p, p_d, p_f)
    gain = entropy_bits(p) - p_det * entropy_bits(post1) - (1.0 - p_det) * entropy_bits(post0)
    return np.maximum(gain, 0.0)  # >= 0 analytically; clip rounding


def discovery(p: NDArray | float, p_d: float, p_f: float) -> NDArray[np.float64]:
    """Eq. 28: ``J_t = (p_d - p_f) p + p_f``."""
    return (p_d - p_f) * np.asarray(p, dtype=np.float64) + p_f


def pheromone_coop(s_a: NDArray, s_r: NDArray) -> NDArray[np.float64]:
    """Eq. 29 (with eq. 6): ``J_c1 = s_a - s_r``."""
    return np.asarray(s_a, dtype=np.float64) - np.asarray(s_r, dtype=np.float64)


def cell_gain_maps(
    p: NDArray, s_a: NDArray, s_r: NDArray, cfg: SearchConfig
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The cell terms of eq. 34 for the planner, each ``(nx, ny)``:

    * ``info``: ``lambda_1 J_e + lambda_2 J_t`` of a cell seen by the sensor (counted once
      per plan; 0 for a cell seen before in the plan or claimed by a peer's plan);
    * ``coop``: ``lambda_3 alpha J_c1`` of the cell the UAV flies over;
    * ``coop_repeat``: ``lambda_3 alpha min(J_c1, 0)`` for a cell the plan (or a peer)
      already passes over: its attraction is spent, its repulsion still counts.
    """
    info = cfg.lambda_entropy * expected_entropy_reduction(p, cfg.p_d, cfg.p_f)
    info = info + cfg.lambda_target * discovery(p, cfg.p_d, cfg.p_f)
    coop = (cfg.lambda_coop * cfg.alpha_coop) * pheromone_coop(s_a, s_r)
    return info, coop, np.minimum(coop, 0.0)


def _unit_dirs() -> NDArray[np.float64]:
    d = DIRS.astype(np.float64)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


#: heading -> unit vector (east, north), shape (8, 2)
UNIT_DIRS: NDArray[np.float64] = _unit_dirs()


def competition_limits(cfg: SearchConfig) -> tuple[float, float]:
    """Eqs. 30-31's two conditions as thresholds with their rounding tolerances: ``(the least
    cos of the angle to a peer inside the forward sector, cos(theta) - 1e-12; the largest
    heading difference in degrees, alpha_th + 1e-9)``."""
    return _limits(cfg.apf_sector_deg, cfg.apf_heading_deg)


@lru_cache(maxsize=16)
def _limits(sector_deg: float, heading_deg: float) -> tuple[float, float]:
    return (math.cos(math.radians(sector_deg)) - 1e-12, heading_deg + 1e-9)


def competition_force(
    pos_i_m: NDArray,
    heading_i: NDArray,
    pos_j_m: NDArray,
    heading_j: NDArray,
    cfg: SearchConfig,
    side: NDArray | float = 1.0,
) -> NDArray[np.float64]:
    """Eqs. 30-31: resultant competition force on UAV ``i`` from peers ``j``.

    ``pos_i_m`` (..., 2) metres and ``heading_i`` (...) of UAV ``i``; ``pos_j_m``
    (P, ..., 2) and ``heading_j`` (P, ...) of the ``P`` peers (broadcasting against
    ``i``'s arrays); ``side`` (P, ...) +1 (i yields to its right) or -1 (to its left)
    for the same-state case. Returns ``F_i`` (..., 2), dimensionless.
    """
    pos_i = np.asarray(pos_i_m, dtype=np.float64)
    pos_j = np.asarray(pos_j_m, dtype=np.float64)
    hi = np.asarray(heading_i, dtype=np.int64)
    hj = np.asarray(heading_j, dtype=np.int64)
    rel = pos_i[None, ...] - pos_j  # from j to i, (P, ..., 2)
    rho = np.hypot(rel[..., 0], rel[..., 1])
    ui = UNIT_DIRS[hi % 8]
    cos_min, dh_max = competition_limits(cfg)
    if rho.size and rho.min() > 0.0:  # no two in one cell: the same values, fewer steps
        cos_sector = np.sum(-rel * ui[None, ...], axis=-1) / rho
        cond1 = (rho < cfg.apf_range_m) & (
            cos_sector >= cos_min)
        dh = np.abs((hi[None, ...] - hj + 4) % 8 - 4) * 45.0
        active = cond1 & (dh <= dh_max)
        mag = np.where(active, cfg.apf_k * np.exp(-cfg.apf_decay_per_m * rho), 0.0)
        return np.sum(mag[..., None] * (rel / rho[..., None]), axis=0)
    uj = UNIT_DIRS[hj % 8]
    # condition 1: within R and j inside i's forward sector [-theta, theta]
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_sector = np.sum(-rel * ui[None, ...], axis=-1) / rho
    in_sector = np.where(rho > 0, cos_sector >= cos_min, True)
    cond1 = (rho < cfg.apf_range_m) & in_sector
    # condition 2: heading difference within alpha_th (headings are multiples of 45 deg)
    dh = np.abs((hi[None, ...] - hj + 4) % 8 - 4) * 45.0
    cond2 = dh <= dh_max
    active = cond1 & cond2
    # direction: from j to i; at rho = 0 along (u_i - u_j), else keep right
    with np.errstate(invalid="ignore", divide="ignore"):
        u = rel / rho[..., None]
    sep = ui[None, ...] - uj
    sep_n = np.hypot(sep[..., 0], sep[..., 1])
    sgn = np.asarray(side, dtype=np.float64)[..., None]
    right = np.broadcast_to(UNIT_DIRS[(hi + 2) % 8][None, ...] * sgn, sep.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        u0 = np.where(sep_n[..., None] > 1e-9, sep / sep_n[..., None], right)
    u = np.where((rho > 0)[..., None], u, u0)
    k = np.where(rho > 0, cfg.apf_k, cfg.apf_k_collision)
    mag = np.where(active, k * np.exp(-cfg.apf_decay_per_m * rho), 0.0)
    return np.sum(mag[..., None] * u, axis=0)


def competition_value(force: NDArray, move_heading: NDArray, cfg: SearchConfig) -> NDArray:
    """Eq. 32: ``J_c2 = exp(gamma_0 |F| cos(beta/2))`` for moves along ``move_heading``.

    ``force`` (..., 2), ``move_heading`` (...). ``cos(beta/2) = sqrt((1 + cos beta) / 2)``
    with ``beta`` in [0, pi] the angle between the force and the move.
    """
    f = np.asarray(force, dtype=np.float64)
    mag = np.hypot(f[..., 0], f[..., 1])
    d = UNIT_DIRS[np.asarray(move_heading, dtype=np.int64) % 8]
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_b = np.sum(f * d, axis=-1) / mag
    cos_half = np.sqrt(np.clip((1.0 + cos_b) * 0.5, 0.0, 1.0))
    return np.exp(cfg.apf_gamma0 * mag * np.where(mag > 0, cos_half, 0.0))


def competition_penalty(force: NDArray, move_heading: NDArray, cfg: SearchConfig) -> NDArray:
    """Eq. 32 shifted by its maximum at the state: ``J_c2 - exp(gamma_0 |F|)`` (<= 0)."""
    f = np.asarray(force, dtype=np.float64)
    mag = np.hypot(f[..., 0], f[..., 1])
    return competition_value(f, move_heading, cfg) - np.exp(cfg.apf_gamma0 * mag)


def coop_value(j_c1: NDArray | float, j_c2: NDArray | float, alpha: float) -> NDArray:
    """Eq. 33: ``J_c = alpha J_c1 + (1 - alpha) J_c2``."""
    return alpha * np.asarray(j_c1, dtype=np.float64) + (1.0 - alpha) * np.asarray(j_c2)


def total_value(j_e: NDArray | float, j_t: NDArray | float, j_c: NDArray | float,
                cfg: SearchConfig) -> NDArray:
    """Eq. 34: ``J = lambda_1 J_e + lambda_2 J_t + lambda_3 J_c``."""
    return (cfg.lambda_entropy * np.asarray(j_e, dtype=np.float64)
            + cfg.lambda_target * np.asarray(j_t) + cfg.lambda_coop * np.asarray(j_c))
