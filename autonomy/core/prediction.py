"""Moving-target prediction of §3.3: ring-shaped Gaussian transition (eqs. 19-24).

Model (§3.3.2-3.3.3). Over one prediction interval ``dt`` a target at ``(x0, y0)``
moves to a point whose coordinates are Gaussian with variance ``delta^2`` (eq. 19,
white acceleration noise of variance ``xi`` over ``m`` sub-steps of ``dt / m``)::

    delta^2 = (dt/m)^4 m (4 m^2 - 1) xi / 12                                  (19)

around a mean on the circle of radius ``v_hat dt`` (eqs. 20-21). The target's
heading is unknown, so the mean's angle is uniform: the transition density is the
ring of Fig. 2b, the average of eq. 22 over ``cfg.ring_headings`` equally spaced
headings. Eq. 23 integrates that density over each destination cell exactly with
``erf`` (the Gaussian is separable in x and y), which gives the kernel
``T(i, j, dt)`` as a ``(2r+1, 2r+1)`` array of cell offsets. The source is taken at
the cell centre, as in eq. 23.

Eq. 24 sums ``T(i, j) p_i`` over sources: for a shift-invariant kernel that is one
2-D convolution of the whole map (``scipy.ndimage.convolve``), not a loop over
cells.

Edge behaviour: **reflecting**. The benchmark's targets reflect specularly at the
area's edges, so probability mass that the kernel carries across an edge is
mirrored back inside (``mode="reflect"``: the mirror axis is the cell boundary).
The kernel is made exactly symmetric in ``dx`` and in ``dy``, which makes the
reflected convolution conserve total mass (up to rounding) everywhere, not only
away from the edges; nothing leaks out and nothing piles up at the border.

How often to predict and how wide the ring is. A ring is the right shape only
while the target keeps its heading. The benchmark's targets (3-5 m/s, heading
re-drawn at Poisson times of mean tau = 600 s) are ballistic for minutes and
diffusive over hours: the per-axis displacement variance is
``v^2 tau (t - tau (1 - exp(-t/tau)))`` (Monte Carlo checked: 0.45 km^2 at 250 s,
12 km^2 at 30 min, 29 km^2 at 1 h). A Markov kernel applied every interval
grows the variance linearly, so it cannot match both regimes. The interval kernel
(:func:`transition_kernel`) spans 250 s (m = 10 steps of 25 s, the paper's m = 10),
whose ring has radius 1 cell, with ``xi`` (:func:`matched_accel_noise`) chosen so that
the variance matches the truth at a one-hour horizon -- the time scale on which a lost
target must be re-found. It over-spreads short horizons (2 km^2 vs 0.45 km^2 per
interval), which only matters within one or two intervals of a sighting. The map
predicts on every step by default with :func:`step_kernel`, whose ``m`` steps add the
variance of one interval kernel; :func:`evidence_kernel` is matched to a few minutes
instead, for the confirmation evidence.

The prior report (§3.3.1) is predicted forward over the report's age by the same
kernel applied ``floor(age / interval)`` times plus one kernel for the remainder,
so the prior and the in-flight prediction are one model (:func:`predict_over`). Over
30 min the result is a broad, flat-topped blob of about 4 km per-axis spread, not a thin
ring: that is what the targets actually do (the Monte Carlo radial density is highest at
the centre at 30 min), and a literal 7.2 km ring would put the mass in the wrong place.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.special import erf

from autonomy.core.kernels import convolve_reflect, separable_reflect
from autonomy.core.kernels import predict_clipped as _fused_clipped
from autonomy.core.kernels import predict_spreads as _fused_spreads
from autonomy.errors import MapError
from protocol.search import SearchConfig

_SQRT2 = math.sqrt(2.0)


def blur_variance_m2(dt_s: float, substeps: int, accel_noise_var: float) -> float:
    """Eq. 19: per-axis variance ``delta^2`` after ``dt_s`` split into ``m`` sub-steps."""
    m = int(substeps)
    sub = dt_s / m
    return sub**4 * m * (4 * m * m - 1) * accel_noise_var / 12.0


def displacement_variance_m2(speed_mps: float, turn_mean_s: float, t_s: float) -> float:
    """Per-axis displacement variance of a constant-speed target whose heading is re-drawn
    uniformly at Poisson times of mean ``turn_mean_s`` (velocity correlation ``exp(-t/tau)``)."""
    tau = float(turn_mean_s)
    return speed_mps**2 * tau * (t_s - tau * (1.0 - math.exp(-t_s / tau)))


def matched_accel_noise(
    speed_mps: float,
    turn_mean_s: float,
    interval_s: float,
    substeps: int,
    match_s: float = 3600.0,
    cell_m: float = 0.0,
) -> float:
    """The ``xi`` (m^2/s^4) for which predicting every ``interval_s`` reproduces the true
    per-axis displacement variance of the targets after ``match_s``.

    Each interval's kernel adds ``(v dt)^2 / 2`` (ring) ``+ delta^2`` (eq. 19) per axis.
    Integrating over cells (eq. 23) adds ``cell_m^2 / 12`` per axis per application; pass
    ``cell_m`` to discount it. Returns 0 if the ring alone already exceeds the target.
    """
    per_interval = displacement_variance_m2(speed_mps, turn_mean_s, match_s) * (
        interval_s / match_s
    )
    ring = 0.5 * (speed_mps * interval_s) ** 2 + cell_m**2 / 12.0
    unit = blur_variance_m2(interval_s, substeps, 1.0)
    return max(0.0, (per_interval - ring) / unit)


def _cell_integrals(edges_lo: NDArray, edges_hi: NDArray, mean: NDArray, sd: float) -> NDArray:
    """Gaussian mass in ``[lo, hi]`` for each mean: shape (len(mean), len(lo))."""
    mu = mean[:, None]
    if sd <= 0.0:
        return ((edges_lo[None, :] <= mu) & (mu < edges_hi[None, :])).astype(np.float64)
    s = _SQRT2 * sd
    return 0.5 * (erf((edges_hi[None, :] - mu) / s) - erf((edges_lo[None, :] - mu) / s))


def transition_kernel(
    cell_m: float, speed_mps: float, dt_s: float, cfg: SearchConfig
) -> NDArray[np.float64]:
    """Cell-integrated ring transition ``T(i, j, dt)`` of eqs. 19-23.

    Returns a ``(2r+1, 2r+1)`` array indexed ``[dx + r, dy + r]`` (dx east, dy north,
    in cells); it sums to 1 and is exactly symmetric under ``dx -> -dx`` and
    ``dy -> -dy``. ``r`` covers the ring plus 5 standard deviations.
    """
    if not (cell_m > 0 and speed_mps >= 0 and dt_s >= 0):
        raise MapError(f"bad kernel arguments cell_m={cell_m} speed={speed_mps} dt={dt_s}")
    delta_m = math.sqrt(blur_variance_m2(dt_s, cfg.prediction_substeps, cfg.accel_noise_var))
    return _ring_kernel(cell_m, speed_mps * dt_s, delta_m, int(cfg.ring_headings))


def kernel_variance_m2(kernel: NDArray[np.float64], cell_m: float) -> float:
    """Per-axis variance (m^2) one application of a symmetric kernel adds to a target's
    position: the second moment of its cell offsets along x (convolutions add these)."""
    r = kernel.shape[0] // 2
    off_m = np.arange(-r, r + 1, dtype=np.float64) * cell_m
    return float(kernel.sum(axis=1) @ off_m**2)


def step_kernel(cell_m: float, step_s: float, cfg: SearchConfig) -> NDArray[np.float64]:
    """The one-decision-step kernel, for prediction on every step: a separable 1-D kernel
    ``(2r+1,)`` over cell offsets (the 2-D kernel is its outer product with itself).

    One step's ring (eqs. 20-22) has the radius ``v-hat step_s`` (100 m at the defaults,
    a tenth of a cell), which is indistinguishable from a blur on the grid, so the step
    kernel is a Gaussian integrated over the cells (eq. 23), centred on the source. Its
    standard deviation is chosen (bisection) so that ``m = prediction_interval_s / step_s``
    applications add exactly the per-axis variance of one application of the interval
    kernel of eqs. 19-23: ``m`` steps spread a target as one jump does, without the jump.
    (Eq. 19's ``delta^2`` taken per step would be ~``m^3`` times smaller, white acceleration
    noise growing as ``dt^3``; matching the variance keeps the interval's calibration,
    :func:`matched_accel_noise`.)
    """
    if not (cell_m > 0 and step_s > 0):
        raise MapError(f"bad kernel arguments cell_m={cell_m} step_s={step_s}")
    m = cfg.prediction_interval_s / step_s
    want = kernel_variance_m2(
        transition_kernel(cell_m, cfg.target_speed_mps, cfg.prediction_interval_s, cfg),
        cell_m) / m

    return _gauss_step_kernel(cell_m, want)


def evidence_kernel(cell_m: float, step_s: float, cfg: SearchConfig) -> NDArray[np.float64]:
    """The one-step kernel of the confirmation evidence (separable 1-D, like
    :func:`step_kernel`): matched to the targets' spread over ``cfg.confirm_horizon_s``,
    the time within which a second look comes, not over an hour.

    Over a few minutes the targets move ballistically (heading changes every ~10 min), so
    the per-axis displacement variance after ``H`` is ``(v-hat H)^2 / 2``; a Markov kernel
    applied every step adds ``(v-hat H)^2 / 2 / (H / step_s)`` per step to match it at
    ``H``. (The search's kernel, calibrated at an hour, spreads a sighting ~5x too fast at
    these horizons, which would dilute a first detection before its second look.)
    """
    if not (cell_m > 0 and step_s > 0):
        raise MapError(f"bad kernel arguments cell_m={cell_m} step_s={step_s}")
    h = max(cfg.confirm_horizon_s, step_s)
    want = 0.5 * (cfg.target_speed_mps * h) ** 2 / (h / step_s)
    return _gauss_step_kernel(cell_m, want)


def _gauss_step_kernel(cell_m: float, want_m2: float) -> NDArray[np.float64]:
    """A cell-integrated Gaussian (separable 1-D, symmetric, unit mass) whose discrete
    per-axis variance is ``want_m2`` (sd found by bisection)."""

    def kern(sd: float) -> NDArray[np.float64]:
        r = max(0, int(math.ceil(5.0 * sd / cell_m - 0.5)))
        offs = np.arange(-r, r + 1, dtype=np.float64) * cell_m
        g = _cell_integrals(offs - 0.5 * cell_m, offs + 0.5 * cell_m, np.zeros(1), sd)[0]
        g = 0.5 * (g + g[::-1])
        return g / g.sum()

    def var(k: NDArray[np.float64]) -> float:
        r = k.shape[0] // 2
        return float(k @ (np.arange(-r, r + 1, dtype=np.float64) * cell_m) ** 2)

    lo, hi = 0.0, math.sqrt(want_m2) + cell_m
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if var(kern(mid)) < want_m2 else (lo, mid)
    out = kern(hi)
    out.setflags(write=False)
    return out


def _ring_kernel(cell_m: float, radius_m: float, delta_m: float,
                 k_head: int) -> NDArray[np.float64]:
    """Eqs. 22-23: the ring of ``radius_m`` blurred by ``delta_m``, averaged over ``k_head``
    headings and integrated over the cells; symmetric, unit mass."""
    r = int(math.ceil((radius_m + 5.0 * delta_m) / cell_m - 0.5))
    r = max(r, 0)
    offs = np.arange(-r, r + 1, dtype=np.float64) * cell_m
    lo, hi = offs - 0.5 * cell_m, offs + 0.5 * cell_m
    if radius_m == 0.0:
        k_head = 1
    ang = 2.0 * np.pi * np.arange(k_head) / k_head  # angle from the x axis (eq. 20)
    gx = _cell_integrals(lo, hi, radius_m * np.cos(ang), delta_m)  # (K, 2r+1)
    gy = _cell_integrals(lo, hi, radius_m * np.sin(ang), delta_m)
    kern = gx.T @ gy / k_head  # eq. 22 averaged over the ring, eq. 23 per cell
    # Exact mirror symmetry (two-operand sums are commutative), then unit mass.
    kern = 0.5 * (kern + kern[::-1, :])
    kern = 0.5 * (kern + kern[:, ::-1])
    total = kern.sum()
    if not total > 0:
        raise MapError("transition kernel has no mass")
    kern = kern / total
    kern.setflags(write=False)
    return kern


def is_symmetric_1d(kernel: NDArray[np.float64]) -> bool:
    """Whether ``kernel`` is a float64 1-D kernel equal to its reverse: the form whose
    prediction runs compiled (:func:`autonomy.core.kernels.separable_reflect` and its
    fused forms)."""
    return (kernel.ndim == 1 and kernel.dtype == np.float64
            and bool(np.array_equal(kernel, kernel[::-1])))


def predict(p: NDArray[np.float64], kernel: NDArray[np.float64],
            out: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Eq. 24 for the whole map: ``p_hat = sum_i T(i, j) p_i`` as one convolution.

    ``p`` (..., nx, ny): one map or a stack of maps (the last two axes are the grid).
    ``kernel``: a 2-D kernel (:func:`transition_kernel`), or a 1-D one applied along both
    axes (:func:`step_kernel`, separable; a symmetric one runs compiled,
    :func:`autonomy.core.kernels.separable_reflect`, with scipy's very bits; a 2-D one that
    is its own flip likewise, :func:`autonomy.core.kernels.convolve_reflect`). Edges reflect
    (mass crossing an edge is mirrored back at the cell boundary), so with these symmetric
    kernels total mass is conserved. ``out``: a C-contiguous float64 array of ``p``'s shape
    to write into (e.g. a slice of a larger stack), returned; else a new array.
    The result is not clamped; the CIM clamps it to ``[p_min, p_max]``.
    """
    p = np.asarray(p, dtype=np.float64)
    if p.ndim < 2 or kernel.ndim not in (1, 2):
        raise MapError(f"predict needs a map and a 1-D or 2-D kernel, got {p.shape} and "
                       f"{kernel.shape}")
    if out is not None and (out.shape != p.shape or out.dtype != np.float64
                            or not out.flags.c_contiguous):
        raise MapError(f"predict's out must be a C-contiguous float64 array of shape {p.shape}")
    stack = p.reshape(-1, *p.shape[-2:])
    into = None if out is None else out.reshape(stack.shape)
    if kernel.ndim == 1:
        if is_symmetric_1d(kernel):
            # compiled, bit-identical to the two correlate1d calls below
            return separable_reflect(stack, kernel, into).reshape(p.shape)
        tmp = ndimage.correlate1d(p, kernel, axis=-1, mode="reflect")
        return ndimage.correlate1d(tmp, kernel, axis=-2, mode="reflect", output=out)
    ra, rb = kernel.shape[0] // 2, kernel.shape[1] // 2
    if (kernel.dtype == np.float64 and kernel.shape[0] % 2 == 1 and kernel.shape[1] % 2 == 1
            and ra <= p.shape[-2] and rb <= p.shape[-1]
            and np.array_equal(kernel, kernel[::-1, ::-1])):
        # compiled, bit-identical to ndimage.convolve below (a kernel that is its own flip and
        # reaches at most one grid side past an edge)
        return convolve_reflect(stack, kernel, into).reshape(p.shape)
    return ndimage.convolve(p, kernel.reshape((1,) * (p.ndim - 2) + kernel.shape),
                            mode="reflect", output=out)


def predict_spreads(q: NDArray[np.float64], kernel: NDArray[np.float64],
                    out: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Each spread of ``q`` (n, nx, ny) predicted (:func:`predict`) and renormalised, times
    the reciprocal of its sum; a symmetric 1-D kernel in one compiled pass per map
    (:func:`autonomy.core.kernels.predict_spreads`, the same bits). ``out`` as
    :func:`predict`'s."""
    if is_symmetric_1d(kernel) and q.ndim == 3:
        return _fused_spreads(q, kernel, out=out)
    r = predict(q, kernel, out=out)
    r *= 1.0 / r.sum(axis=(-2, -1), keepdims=True)
    return r


def predict_clipped(p: NDArray[np.float64], kernel: NDArray[np.float64], lo: float, hi: float,
                    out: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """One map ``p`` (nx, ny) predicted (:func:`predict`) and clipped to ``[lo, hi]``; a
    symmetric 1-D kernel in one compiled pass (:func:`autonomy.core.kernels.predict_clipped`,
    the same bits). ``out`` as :func:`predict`'s."""
    if is_symmetric_1d(kernel) and p.ndim == 2:
        return _fused_clipped(p, kernel, lo, hi, out=out)
    r = predict(p, kernel, out=out)
    return np.clip(r, lo, hi, out=r)


def predict_over(
    p: NDArray[np.float64], cell_m: float, elapsed_s: float, cfg: SearchConfig
) -> NDArray[np.float64]:
    """Predict ``p`` forward by ``elapsed_s``: the interval kernel ``floor(elapsed /
    interval)`` times, then one kernel for the remainder (no clamping)."""
    if elapsed_s < 0:
        raise MapError(f"elapsed_s must be >= 0, got {elapsed_s}")
    interval = cfg.prediction_interval_s
    n_full = int(math.floor(elapsed_s / interval + 1e-9))
    rest = elapsed_s - n_full * interval
    out = np.asarray(p, dtype=np.float64)
    if n_full:
        k = transition_kernel(cell_m, cfg.target_speed_mps, interval, cfg)
        for _ in range(n_full):
            out = predict(out, k)
    if rest > 1e-6:
        out = predict(out, transition_kernel(cell_m, cfg.target_speed_mps, rest, cfg))
    return out


def prior_from_report(
    shape: tuple[int, int],
    cell_m: float,
    report_xy_m: NDArray,
    sigma_m: float,
    elapsed_s: float,
    cfg: SearchConfig,
) -> NDArray[np.float64]:
    """Prior existence map ``(nx, ny)`` from the intelligence report of §3.3.1.

    ``report_xy_m``: (T, 2) reported target positions at t0, metres, x east / y north from
    the area's south-west corner (cell ``ix = floor(x / cell_m)``), each with a Gaussian
    error ``sigma_m``. Each target contributes its Gaussian integrated over the cells
    (``erf``), truncated to the area and renormalised to one target (it is known to be
    inside). With ``cfg.use_prediction`` the map is then predicted forward over
    ``elapsed_s`` (the UAVs enter ``elapsed_s`` after t0); without it the stale report is
    used as is. ``cfg.prior_background_p`` is added everywhere and the result clamped to
    ``[p_min, p_max]``.
    """
    gx, gy = _report_marginals(shape, cell_m, report_xy_m, sigma_m)
    p = gx.T @ gy  # sum over targets of the separable per-target masses
    if cfg.use_prediction and elapsed_s > 0:
        p = predict_over(p, cell_m, elapsed_s, cfg)
    p = p + cfg.prior_background_p
    return np.clip(p, cfg.p_min, cfg.p_max)


def _report_marginals(shape: tuple[int, int], cell_m: float, report_xy_m: NDArray,
                      sigma_m: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Each reported target's Gaussian integrated over the columns (T, nx) and the rows
    (T, ny), each normalised inside the area (a report so far outside that no mass is
    inside goes to the nearest edge cell)."""
    nx, ny = int(shape[0]), int(shape[1])
    xy = np.asarray(report_xy_m, dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(xy)):
        raise MapError("report positions must be finite")
    if sigma_m < 0 or cell_m <= 0 or nx < 1 or ny < 1:
        raise MapError(f"bad prior arguments shape={shape} cell_m={cell_m} sigma={sigma_m}")
    ex = np.arange(nx, dtype=np.float64) * cell_m
    ey = np.arange(ny, dtype=np.float64) * cell_m
    gx = _cell_integrals(ex, ex + cell_m, xy[:, 0], sigma_m)  # (T, nx)
    gy = _cell_integrals(ey, ey + cell_m, xy[:, 1], sigma_m)  # (T, ny)
    for g, e, col in ((gx, ex, 0), (gy, ey, 1)):
        empty = g.sum(axis=1) <= 1e-300
        if np.any(empty):
            idx = np.clip(np.floor(xy[empty, col] / cell_m), 0, len(e) - 1).astype(np.int64)
            g[empty] = 0.0
            g[np.flatnonzero(empty), idx] = 1.0
    return gx / gx.sum(axis=1, keepdims=True), gy / gy.sum(axis=1, keepdims=True)


def spreads_from_report(
    shape: tuple[int, int],
    cell_m: float,
    report_xy_m: NDArray,
    sigma_m: float,
    elapsed_s: float,
    cfg: SearchConfig,
) -> NDArray[np.float64]:
    """Each reported target's own spread (T, nx, ny), each summing to 1: the per-target form
    of :func:`prior_from_report` (the same Gaussian, predicted forward the same way), for
    :class:`autonomy.core.belief.TargetBelief`."""
    gx, gy = _report_marginals(shape, cell_m, report_xy_m, sigma_m)
    out = np.einsum("ti,tj->tij", gx, gy)
    if cfg.use_prediction and elapsed_s > 0:
        for t in range(out.shape[0]):
            q = predict_over(out[t], cell_m, elapsed_s, cfg)
            out[t] = q / q.sum()
    return out

