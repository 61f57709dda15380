"""Compiled inner loops of the search core (numba), each bit-identical to the scipy or numpy
form it stands in for.

The map's step is a few whole-grid filters per decision step: the belief's prediction (a
separable symmetric kernel with reflecting edges over a stack of ``K + 1`` maps,
:func:`autonomy.core.prediction.predict`, fused with the spreads' renormalisation and the
background's clip; a 2-D one for the report's spreads) and the pheromones' spread to the
eight neighbours with eq. 2's release (:meth:`autonomy.core.cim.CIM.advance`), the step's
looked-at cells counted and, for looks of the sensor model, folded (the belief's likelihood
factors and its components' eq. 7, eq. 7 on the evidence, eqs. 1 and 5, the visits; the
looks checked and their order tested), and the planner's map finished from ``w @ q``. A
decision computes its window's gains (``costs.cell_gain_maps``; numba's ``log2`` gave
numpy's bits on each of 20 million values tried on the project's machine), the sequences it
can fly and the best of them (each prefix of the sequence table summed once); one with near
peers adds their terms: the near peers found in the planner's ``PeerTable`` and their states
read, the window cells they claim (the planner's ``_Context``), the separation's conflict
counts (:class:`autonomy.core.separation.PeerLegs`, looked up in lists built once per table)
and the competition forces on the plan's states (each peer pair's terms read by its cell
offset), added to the sequences' steps in one pass -- for the planner's exhaustive search,
all in one call (:func:`peer_decision`). ``scipy.ndimage`` and numpy run these
through many small calls; the loops below do the same arithmetic in the same order --
``scipy.ndimage.correlate1d``'s symmetric form ``x[0] h[r] + sum_t (x[t - r] + x[r - t])
h[t]`` for ``t = 0 .. r-1``, ``ndimage.convolve``'s sum over the kernel's weights above
``DBL_EPSILON`` in C order from ``0.0``, the forces summed in the peers' order (the
planner's penalties with numba's ``exp``, which gave numpy's bits on every value tried here
and is checked against it by the tests; ``competition_forces`` with numpy's own between two
passes), integer look-ups and boolean marks as they are -- so the maps and every plan made from
them are the same to the last bit (``tests/autonomy/core/test_kernels.py`` compares each
with its reference element for element, edges and odd shapes included). No ``fastmath``:
reordering or fusing the sums would change the bits.

The functions compile on first use and are cached on disk (``cache=True``) beside this
module; :func:`warm_up` loads them (the planner's ``warm_up`` calls it);
``NUMBA_DISABLE_JIT=1`` runs them as plain Python (slowly) where numba cannot compile.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(inline="always")
def _reflect(i: int, n: int) -> int:
    """Index ``i`` folded into ``0 .. n-1`` by ``scipy.ndimage``'s ``reflect`` mode (the
    mirror axis is the cell boundary: ``d c b a | a b c d | d c b a``)."""
    while i < 0 or i >= n:
        if i < 0:
            i = -i - 1
        if i >= n:
            i = 2 * n - i - 1
    return i


@numba.njit(inline="always")
def _taps(x: NDArray[np.float64], i: int, n: int, h: NDArray[np.float64], r: int) -> float:
    """``x[i] h[r] + sum_t (x[i - d] + x[i + d]) h[t]`` (``d = r - t``, reflected indices),
    added in scipy's order: one cell of a row near an edge."""
    acc = x[i] * h[r]
    for t in range(r):
        d = r - t
        acc += (x[_reflect(i - d, n)] + x[_reflect(i + d, n)]) * h[t]
    return acc


@numba.njit(cache=True)
def _separable_map(row_src: NDArray[np.float64], h: NDArray[np.float64],
                   tmp: NDArray[np.float64], acc: NDArray[np.float64],
                   out: NDArray[np.float64]) -> None:  # pragma: no cover - compiled
    """One map (nx, ny) of :func:`separable_reflect` into ``out``; ``tmp`` (nx, ny) and
    ``acc`` (ny,) are scratch. Kernels of 3 and 5 taps (the evidence's and the step's) add
    each cell's terms in one expression, in the order of the general loop below, so in
    vector registers without a store between the terms."""
    nx, ny = row_src.shape
    r = h.shape[0] // 2
    hr = h[r]
    if r in (1, 2) and ny > 2 * r:
        h0, h1 = h[0], h[1]
        for i in range(nx):
            row = row_src[i]
            o = tmp[i]
            for j in range(r):
                o[j] = _taps(row, j, ny, h, r)
                o[ny - 1 - j] = _taps(row, ny - 1 - j, ny, h, r)
            if r == 1:
                a, c, e, mid = row[:ny - 2], row[1:ny - 1], row[2:], o[1:ny - 1]
                for j in range(ny - 2):
                    mid[j] = c[j] * hr + (a[j] + e[j]) * h0
            else:
                a, b, c, d, e = row[:ny - 4], row[1:ny - 3], row[2:ny - 2], row[3:ny - 1], row[4:]
                mid = o[2:ny - 2]
                for j in range(ny - 4):
                    mid[j] = (c[j] * hr + (a[j] + e[j]) * h0) + (b[j] + d[j]) * h1
        for i in range(nx):
            o = out[i]
            tc = tmp[i]
            if r == 1:
                ta, te = tmp[_reflect(i - 1, nx)], tmp[_reflect(i + 1, nx)]
                for j in range(ny):
                    o[j] = tc[j] * hr + (ta[j] + te[j]) * h0
            else:
                ta, tb = tmp[_reflect(i - 2, nx)], tmp[_reflect(i - 1, nx)]
                td, te = tmp[_reflect(i + 1, nx)], tmp[_reflect(i + 2, nx)]
                for j in range(ny):
                    o[j] = (tc[j] * hr + (ta[j] + te[j]) * h0) + (tb[j] + td[j]) * h1
        return
    # along the last axis (scipy's first pass, axis=-1), a tap pair at a time: the pair
    # at distance d = r - t, reflected only within d of an edge; the interior through
    # slices, whose indices from 0 let the loop run in vector registers
    for i in range(nx):
        row = row_src[i]
        o = tmp[i]
        for j in range(ny):
            o[j] = row[j] * hr
        for t in range(r):
            ht = h[t]
            d = r - t
            for j in range(min(d, ny)):
                o[j] += (row[_reflect(j - d, ny)] + row[_reflect(j + d, ny)]) * ht
            if ny > 2 * d:
                lo_x, hi_x, mid = row[:ny - 2 * d], row[2 * d:], o[d:ny - d]
                for j in range(ny - 2 * d):
                    mid[j] += (lo_x[j] + hi_x[j]) * ht
            for j in range(max(d, ny - d), ny):
                o[j] += (row[_reflect(j - d, ny)] + row[_reflect(j + d, ny)]) * ht
    # along the axis before it (axis=-2), a row at a time
    for i in range(nx):
        for j in range(ny):
            acc[j] = tmp[i, j] * hr
        for t in range(r):
            lo = _reflect(i + t - r, nx)
            hi = _reflect(i + r - t, nx)
            ht = h[t]
            for j in range(ny):
                acc[j] += (tmp[lo, j] + tmp[hi, j]) * ht
        o = out[i]
        for j in range(ny):
            o[j] = acc[j]


@numba.njit(cache=True)
def _separable_reflect(p: NDArray[np.float64], h: NDArray[np.float64], out: NDArray[np.float64],
                       renormalise: bool) -> None:  # pragma: no cover - compiled
    """Each map of ``p`` (n, nx, ny) by :func:`_separable_map` into ``out``; with
    ``renormalise``, then times the reciprocal of its sum (numpy's pairwise sum)."""
    n_maps, nx, ny = p.shape
    tmp = np.empty((nx, ny))
    acc = np.empty(ny)
    for m in range(n_maps):
        o = out[m]
        _separable_map(p[m], h, tmp, acc, o)
        if renormalise:
            flat = o.reshape(nx * ny)
            inv = 1.0 / _pairwise_sum(flat, nx * ny)
            for c in range(nx * ny):
                flat[c] = flat[c] * inv


@numba.njit(cache=True)
def _block_sum(a: NDArray[np.float64], lo: int, n: int) -> float:  # pragma: no cover
    """numpy's sum of a run of at most 128: one by one below 8, else eight running sums
    combined pairwise and the rest one by one."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    end = n - n % 8
    while i < end:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@numba.njit(cache=True)
def _pairwise_sum(a: NDArray[np.float64], n: int) -> float:  # pragma: no cover - compiled
    """``a[:n].sum()`` (``a`` 1-D) as numpy adds a contiguous run (its ``pairwise_sum``):
    a run longer than 128 is cut in two at a multiple of 8 near its middle and the halves'
    sums added; shorter runs by :func:`_block_sum`. Walked with explicit stacks rather
    than by recursion (numba's disk cache does not keep recursive functions safely); the
    tests compare it with ``np.sum``."""
    if n <= 128:
        return _block_sum(a, 0, n)
    depth = 64  # halving from 2**63 cells: more than any map
    los = np.empty(depth, dtype=np.int64)
    lens = np.empty(depth, dtype=np.int64)
    stage = np.zeros(depth, dtype=np.int64)
    vals = np.empty(depth)
    sp, vp = 0, 0
    los[0], lens[0] = 0, n
    while sp >= 0:
        lo, m = los[sp], lens[sp]
        if m <= 128:
            vals[vp] = _block_sum(a, lo, m)
            vp += 1
            sp -= 1
            continue
        half = m // 2
        half -= half % 8
        if stage[sp] == 0:  # the first half next
            stage[sp] = 1
            sp += 1
            los[sp], lens[sp], stage[sp] = lo, half, 0
        elif stage[sp] == 1:  # then the second
            stage[sp] = 2
            sp += 1
            los[sp], lens[sp], stage[sp] = lo + half, m - half, 0
        else:  # both summed: add them
            vp -= 1
            vals[vp - 1] = vals[vp - 1] + vals[vp]
            sp -= 1
    return vals[0]


@numba.njit(cache=True)
def _predict_clipped(p: NDArray[np.float64], h: NDArray[np.float64], lo: float, hi: float,
                     out: NDArray[np.float64]) -> None:  # pragma: no cover - compiled
    nx, ny = p.shape
    tmp = np.empty((nx, ny))
    acc = np.empty(ny)
    _separable_map(p, h, tmp, acc, out)
    for i in range(nx):
        o = out[i]
        for j in range(ny):
            o[j] = min(max(o[j], lo), hi)


def _out_for(src: NDArray[np.float64], out: NDArray[np.float64] | None) -> NDArray[np.float64]:
    """``out`` checked (C-contiguous float64 of ``src``'s shape), or a new array."""
    if out is None:
        return np.empty_like(src)
    if out.shape != src.shape or out.dtype != np.float64 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous float64 array of shape {src.shape}")
    return out


def separable_reflect(p: NDArray[np.float64], h: NDArray[np.float64],
                      out: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """``correlate1d(correlate1d(p, h, axis=-1), h, axis=-2)``, both ``mode="reflect"``.

    ``p`` (n, nx, ny) float64, ``h`` (2r+1,) float64 and exactly symmetric (``h == h[::-1]``,
    which the caller checks). Returns ``out`` (C-contiguous, p's shape) or a new array.
    """
    src = np.ascontiguousarray(p, dtype=np.float64)
    res = _out_for(src, out)
    _separable_reflect(src, np.ascontiguousarray(h, dtype=np.float64), res, False)
    return res


def predict_spreads(q: NDArray[np.float64], h: NDArray[np.float64],
                    out: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Each map of ``q`` (n, nx, ny) through :func:`separable_reflect` and renormalised by
    the reciprocal of its sum: ``r = separable_reflect(q, h); r * (1.0 / r.sum(axis=(1, 2),
    keepdims=True))`` (numpy's pairwise sum; a product, a third of a division's time here),
    in one pass over each map and to the same bits. ``h`` as there (symmetric, checked by the
    caller). Returns ``out`` (C-contiguous, q's shape) or a new array."""
    src = np.ascontiguousarray(q, dtype=np.float64)
    res = _out_for(src, out)
    _separable_reflect(src, np.ascontiguousarray(h, dtype=np.float64), res, True)
    return res


def predict_clipped(p: NDArray[np.float64], h: NDArray[np.float64], lo: float, hi: float,
                    out: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """One map ``p`` (nx, ny) through :func:`separable_reflect` and clipped to ``[lo, hi]``:
    ``np.clip(separable_reflect(p[None], h)[0], lo, hi)`` in one pass, to the same bits.
    Returns ``out`` (C-contiguous, p's shape) or a new array."""
    src = np.ascontiguousarray(p, dtype=np.float64)
    res = _out_for(src, out)
    _predict_clipped(src, np.ascontiguousarray(h, dtype=np.float64), float(lo), float(hi),
                     res)
    return res


@numba.njit(cache=True)
def _correlate_reflect(p: NDArray[np.float64], k: NDArray[np.float64],
                       out: NDArray[np.float64]) -> None:  # pragma: no cover - compiled
    n_maps, nx, ny = p.shape
    ka, kb = k.shape
    ra, rb = ka // 2, kb // 2
    eps = np.finfo(np.float64).eps
    xp = np.empty((nx + 2 * ra, ny + 2 * rb))  # the map, reflect-padded
    for m in range(n_maps):
        for i in range(nx + 2 * ra):
            si = _reflect(i - ra, nx)
            for j in range(ny + 2 * rb):
                xp[i, j] = p[m, si, _reflect(j - rb, ny)]
        for i in range(nx):
            o = out[m, i]
            for j in range(ny):
                o[j] = 0.0
            for a in range(ka):
                row = xp[i + a]
                for b in range(kb):
                    w = k[a, b]
                    if abs(w) <= eps:  # ndimage leaves such weights out of the footprint
                        continue
                    src = row[b:b + ny]
                    for j in range(ny):
                        o[j] += src[j] * w


def convolve_reflect(p: NDArray[np.float64], k: NDArray[np.float64],
                     out: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """``ndimage.convolve(p, k[None], mode="reflect")`` for a stack ``p`` (n, nx, ny) float64
    and a 2-D kernel ``k`` of odd sides that is its own flip (``k == k[::-1, ::-1]``, which
    the caller checks): each cell's sum over the weights above ``DBL_EPSILON`` in C order
    from 0.0, as ndimage adds them, a row of cells at a time. Returns ``out`` (C-contiguous,
    p's shape) or a new array."""
    src = np.ascontiguousarray(p, dtype=np.float64)
    res = _out_for(src, out)
    _correlate_reflect(src, np.ascontiguousarray(k, dtype=np.float64), res)
    return res


@numba.njit(cache=True)
def _spread8(s: NDArray[np.float64], g: float, e: float,
             out: NDArray[np.float64]) -> None:  # pragma: no cover - compiled
    nx, ny = s.shape
    w = 0.125
    keep, stay = 1.0 - e, 1.0 - g
    # the edge cells: the neighbours in C order from 0.0, a missing one adding 0.0 (as
    # ndimage's constant mode does)
    for i in range(nx):
        for j in range(ny):
            if 0 < i < nx - 1 and 0 < j < ny - 1:
                continue
            tmp = 0.0
            for di in (-1, 0, 1):
                ii = i + di
                for dj in (-1, 0, 1):
                    if di == 0 and dj == 0:
                        continue
                    jj = j + dj
                    if 0 <= ii < nx and 0 <= jj < ny:
                        tmp += s[ii, jj] * w
                    else:
                        tmp += 0.0 * w
            out[i, j] = keep * (stay * s[i, j] + g * tmp)
    # the inner cells: the same sum in one expression, in vector registers
    for i in range(1, nx - 1):
        up, mid, down = s[i - 1], s[i], s[i + 1]
        o = out[i]
        for j in range(1, ny - 1):
            tmp = (((((((0.0 + up[j - 1] * w) + up[j] * w) + up[j + 1] * w) + mid[j - 1] * w)
                     + mid[j + 1] * w) + down[j - 1] * w) + down[j] * w) + down[j + 1] * w
            o[j] = keep * (stay * mid[j] + g * tmp)


def spread8(s: NDArray[np.float64], g: float, e: float) -> NDArray[np.float64]:
    """Eqs. 4-5 after release, ``(1 - e) [(1 - g) s + g inflow]`` with ``inflow =
    ndimage.convolve(s, N8 / 8, mode="constant", cval=0.0)`` (``N8`` the eight neighbours):
    ``s`` (nx, ny) float64, a new array of its shape."""
    src = np.ascontiguousarray(s, dtype=np.float64)
    out = np.empty_like(src)
    _spread8(src, float(g), float(e), out)
    return out


@numba.njit(cache=True)
def _release_spread8(s: NDArray[np.float64], last_visit: NDArray[np.int64], step: int,
                     revisit: int, release: float, g: float, e: float,
                     out: NDArray[np.float64]) -> None:  # pragma: no cover - compiled
    nx, ny = s.shape
    src = np.empty((nx, ny))
    for i in range(nx):
        for j in range(ny):
            k = 1.0 if step - last_visit[i, j] > revisit else 0.0
            src[i, j] = s[i, j] + k * release
    _spread8(src, g, e, out)


def release_spread8(s: NDArray[np.float64], last_visit: NDArray[np.int64], step: int,
                    revisit_steps: int, release: float, g: float,
                    e: float) -> NDArray[np.float64]:
    """Eq. 2's release then :func:`spread8`: ``spread8(s + ((step - last_visit) >
    revisit_steps) * release, g, e)`` in one call, to the same bits. ``s`` (nx, ny) float64,
    ``last_visit`` (nx, ny) int64 (steps, far below any step where never visited); a new
    array."""
    src = np.ascontiguousarray(s, dtype=np.float64)
    out = np.empty_like(src)
    _release_spread8(src, np.ascontiguousarray(last_visit, dtype=np.int64), int(step),
                     int(revisit_steps), float(release), float(g), float(e), out)
    return out


@numba.njit(cache=True)
def _finish_planner_map(p: NDArray[np.float64], lam: NDArray[np.float64], p_min: float,
                        p_max: float, ev: NDArray[np.float64], det_step: NDArray[np.int64],
                        revisit_p: float, since: int,
                        promote: bool) -> None:  # pragma: no cover - compiled
    for c in range(p.shape[0]):
        v = min(max(p[c] + lam[c], p_min), p_max)
        if promote and ev[c] >= revisit_p and det_step[c] >= since and ev[c] > v:
            v = ev[c]
        p[c] = v


def finish_planner_map(p: NDArray[np.float64], lam: NDArray[np.float64], p_min: float,
                       p_max: float, ev: NDArray[np.float64] | None = None,
                       det_step: NDArray[np.int64] | None = None, revisit_p: float = 0.0,
                       since: int = 0) -> NDArray[np.float64]:
    """The planner's map from the belief's weighted spreads, in place: ``p = clip(p + lam,
    p_min, p_max)``, then, given ``ev``, at the cells with ``ev >= revisit_p`` and
    ``det_step >= since`` at least ``ev`` (:meth:`autonomy.core.cim.CIM.planner_map`'s
    steps, to the same bits). ``p`` (nx, ny) float64 C-contiguous and writable, the others
    of its shape. Returns ``p``."""
    if not (p.dtype == np.float64 and p.flags.c_contiguous and p.flags.writeable):
        raise ValueError("p must be a writable C-contiguous float64 array")
    flat = p.reshape(-1)
    lam_f = np.ascontiguousarray(lam, dtype=np.float64).reshape(-1)
    if ev is None or det_step is None:
        _finish_planner_map(flat, lam_f, float(p_min), float(p_max), lam_f,
                            np.zeros(1, dtype=np.int64), 0.0, 0, False)
    else:
        _finish_planner_map(flat, lam_f, float(p_min), float(p_max),
                            np.ascontiguousarray(ev, dtype=np.float64).reshape(-1),
                            np.ascontiguousarray(det_step, dtype=np.int64).reshape(-1),
                            float(revisit_p), int(since), True)
    return p


def _plain(a: NDArray, dtype: type) -> NDArray:
    """``a`` as a writable C-contiguous array of ``dtype`` (copied only if it is not one): the
    one compiled form of a loop serves looks decoded from a message (read-only) too."""
    if a.dtype == dtype and a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(a, dtype=dtype, order="C")


@numba.njit(cache=True)
def _looked_cells(flat: NDArray[np.int64], detected: NDArray[np.bool_]
                  ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64],
                             NDArray[np.int64]]:  # pragma: no cover - compiled
    k = flat.shape[0]
    order = np.argsort(flat, kind="mergesort")
    inv = np.empty(k, dtype=np.int64)
    cells = np.empty(k, dtype=np.int64)
    n_look = np.zeros(k, dtype=np.int64)
    n_det = np.zeros(k, dtype=np.int64)
    c = -1
    for a in range(k):
        i = order[a]
        if c < 0 or flat[i] != cells[c]:
            c += 1
            cells[c] = flat[i]
        inv[i] = c
        n_look[c] += 1
        if detected[i]:
            n_det[c] += 1
    n = c + 1
    return cells[:n].copy(), n_look[:n].copy(), n_det[:n].copy(), inv


def looked_cells(flat: NDArray[np.int64], detected: NDArray[np.bool_]
                 ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64],
                            NDArray[np.int64]]:
    """The distinct cells of looks at flat cell ids ``flat`` (K,) int64 with outcomes
    ``detected`` (K,) bool: ``(cells, n_look, n_det, inv)`` -- ``np.unique(flat,
    return_inverse=True)``'s sorted cells and each look's index into them, with the looks
    and the detections counted per cell (all int64). Read-only inputs (a peer's looks
    decoded from a message) are copied, so that one compiled form serves every call."""
    return _looked_cells(_plain(flat, np.int64), _plain(detected, np.bool_))


@numba.njit(cache=True)
def _look_factors(inv: NDArray[np.int64], detected: NDArray[np.bool_], n_cells: int,
                  lr_det: float, lr_miss: float) -> NDArray[np.float64]:  # pragma: no cover
    sums = np.zeros(n_cells)
    for i in range(inv.shape[0]):
        v = lr_det if detected[i] else lr_miss
        sums[inv[i]] += min(max(v, -30.0), 30.0)
    return np.exp(sums)


def look_factors(inv: NDArray[np.int64], detected: NDArray[np.bool_], n_cells: int,
                 lr_det: float, lr_miss: float) -> NDArray[np.float64]:
    """Per looked-at cell (C,), ``exp`` of the sum of its looks' sensor-model log likelihood
    ratios (``lr_det`` for a detection, ``lr_miss`` for a miss, each clipped to
    ``[-30, 30]``), added in the looks' order from 0 -- ``np.exp(np.bincount(inv,
    weights=np.clip(np.where(detected, lr_det, lr_miss), -30, 30)))``; ``inv`` (K,) each
    look's cell (:func:`looked_cells`)."""
    return _look_factors(_plain(inv, np.int64), _plain(detected, np.bool_), int(n_cells),
                         float(lr_det), float(lr_miss))


@numba.njit(cache=True)
def fold_looked_cells(flat: NDArray[np.int64], n_look: NDArray[np.int64],
                      n_det: NDArray[np.int64], ev: NDArray[np.float64],
                      chi: NDArray[np.float64], s_r: NDArray[np.float64],
                      last_visit: NDArray[np.int64], visits: NDArray[np.int64], step: int,
                      log_pd: float, log1m_pd: float, log_pf: float, log1m_pf: float,
                      p_min: float, p_max: float, mu: float,
                      release: float) -> None:  # pragma: no cover - compiled
    """The CIM's per-cell step at the looked-at cells ``flat`` (C,) with ``n_look`` looks
    and ``n_det`` detections each, on flat (C-order) maps, in place: eq. 7 on the evidence
    ``ev`` with the sensor model (:func:`autonomy.core.evidence.bayes_cells`: posterior odds
    = prior odds ``L1 / L0``, a NaN posterior keeps the prior, clipped to ``[p_min,
    p_max]``), eq. 1 on ``chi`` (times ``mu ** n_look``), eq. 5's release on ``s_r``, the
    visit step and count."""
    for c in range(flat.shape[0]):
        a = flat[c]
        d = float(n_det[c])
        m = float(n_look[c] - n_det[c])
        log_l1 = d * log_pd + m * log1m_pd
        log_l0 = d * log_pf + m * log1m_pf
        p0 = ev[a]
        ratio = np.exp(log_l0 - log_l1) * ((1.0 - p0) / p0)
        post = 1.0 / (1.0 + ratio)
        if np.isnan(post):  # contradictory evidence with p_d = 1, p_f = 0
            post = p0
        ev[a] = min(max(post, p_min), p_max)
        chi[a] *= mu ** float(n_look[c])
        s_r[a] += n_look[c] * release
        last_visit[a] = step
        visits[a] += n_look[c]


@numba.njit(cache=True)
def _looked_factors(flat: NDArray[np.int64], f: NDArray[np.float64]
                    ) -> tuple[bool, NDArray[np.int64], NDArray[np.float64],
                               NDArray[np.float64]]:  # pragma: no cover - compiled
    n = f.shape[0]
    ok = True
    keep = 0
    for c in range(n):
        fc = f[c]
        if not (np.isfinite(fc) and fc > 0.0):
            ok = False
        if fc - 1.0 != 0.0:
            keep += 1
    k_flat = np.empty(keep, dtype=np.int64)
    k_f = np.empty(keep)
    k_g = np.empty(keep)
    j = 0
    for c in range(n):
        g = f[c] - 1.0
        if g != 0.0:
            k_flat[j], k_f[j], k_g[j] = flat[c], f[c], g
            j += 1
    return ok, k_flat, k_f, k_g


def looked_factors(flat: NDArray[np.int64], f: NDArray[np.float64]
                   ) -> tuple[bool, NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """The belief's looks checked and kept where they change something: ``(ok, flat', f',
    g')`` with ``ok`` whether every ``f`` (C,) is finite and > 0, and the cells whose
    ``g = f - 1`` is not 0, in their order (``flat`` (C,) their flat ids)."""
    return _looked_factors(_plain(flat, np.int64), _plain(f, np.float64))


@numba.njit(cache=True)
def _fold_spreads(q: NDArray[np.float64], w: NDArray[np.float64], lam: NDArray[np.float64],
                  flat: NDArray[np.int64], f: NDArray[np.float64], g: NDArray[np.float64],
                  qx: NDArray[np.float64], s: NDArray[np.float64]
                  ) -> None:  # pragma: no cover - compiled
    n_k = q.shape[0]
    n_c = flat.shape[0]
    for m in range(n_k):
        wm = w[m]
        z = 1.0 + wm * s[m]
        w[m] = min(max(wm * (1.0 + s[m]) / z, 0.0), 1.0)
        qm = q[m]
        for c in range(n_c):
            qm[flat[c]] = qx[m, c] * f[c]
        inv = 1.0 / (1.0 + s[m])
        for c in range(qm.shape[0]):
            qm[c] = qm[c] * inv
    for c in range(n_c):
        lx = lam[flat[c]]
        lam[flat[c]] = lx * f[c] / (1.0 + lx * g[c])


def fold_spreads(q: NDArray[np.float64], w: NDArray[np.float64], lam: NDArray[np.float64],
                 flat: NDArray[np.int64], f: NDArray[np.float64], g: NDArray[np.float64],
                 qx: NDArray[np.float64], s: NDArray[np.float64]) -> None:
    """Eq. 7 on the belief's components, in place: ``w <- clip(w (1 + s) / (1 + w s), 0,
    1)``; ``q <- q f`` at the looked cells, then ``q <- q * (1 / (1 + s))`` everywhere; the
    background's ``lam <- lam f / (1 + lam g)`` at the looked cells. ``q`` (K, C_all) the
    spreads over the flat cells, ``w`` (K,) the weights, ``lam`` (C_all,) the background,
    all writable and C-contiguous; ``flat``, ``f``, ``g`` (C,) the looked cells (``g = f - 1
    != 0``); ``qx`` (K, C) the spreads there and ``s = qx @ g`` (K,), numpy's."""
    _fold_spreads(q, w, lam, flat, f, g, qx, s)


@numba.njit(cache=True)
def _first_bad_look(step: NDArray[np.int64], ix: NDArray[np.int64], iy: NDArray[np.int64],
                    at_step: int, nx: int, ny: int) -> tuple[int, int]:  # pragma: no cover
    for i in range(step.shape[0]):
        if step[i] != at_step:
            return 1, i
    for i in range(ix.shape[0]):
        if ix[i] < 0 or ix[i] >= nx or iy[i] < 0 or iy[i] >= ny:
            return 2, i
    return 0, -1


def first_bad_look(step: NDArray[np.int64], ix: NDArray[np.int64], iy: NDArray[np.int64],
                   at_step: int, nx: int, ny: int) -> tuple[int, int]:
    """``(0, -1)`` if every look (K,) is stamped ``at_step`` and lies in the ``nx x ny``
    grid; else ``(1, i)`` for the first look of another stamp, or (no such look) ``(2,
    i)`` for the first outside the grid."""
    i64 = np.int64
    code, i = _first_bad_look(_plain(step, i64), _plain(ix, i64), _plain(iy, i64), int(at_step),
                              int(nx), int(ny))
    return int(code), int(i)


@numba.njit(cache=True)
def _in_look_order(step: NDArray[np.int64], uav: NDArray[np.int64], ix: NDArray[np.int64],
                   iy: NDArray[np.int64], detected: NDArray[np.bool_]) -> bool:  # pragma: no cover
    for i in range(1, step.shape[0]):
        a = (step[i - 1], uav[i - 1], ix[i - 1], iy[i - 1], int(detected[i - 1]))
        b = (step[i], uav[i], ix[i], iy[i], int(detected[i]))
        if b < a:
            return False
    return True


def in_look_order(step: NDArray[np.int64], uav: NDArray[np.int64], ix: NDArray[np.int64],
                  iy: NDArray[np.int64], detected: NDArray[np.bool_]) -> bool:
    """Whether the looks (K,) are already in ``(step, uav, ix, iy, detected)`` order (so a
    stable sort of them is the identity)."""
    i64 = np.int64
    return bool(_in_look_order(_plain(step, i64), _plain(uav, i64), _plain(ix, i64),
                               _plain(iy, i64), _plain(detected, np.bool_)))


@numba.njit(inline="always")
def _entropy_bits(p: float) -> float:
    """``costs.entropy_bits`` of one value: 0 outside (0, 1)."""
    if p <= 0.0 or p >= 1.0:
        return 0.0
    q = 1.0 - p
    return -(p * np.log2(p) + q * np.log2(q))


@numba.njit(cache=True)
def _gain_window(p: NDArray[np.float64], s_a: NDArray[np.float64], s_r: NDArray[np.float64],
                 x0: int, y0: int, p_d: float, p_f: float, l_e: float, l_t: float, c: float,
                 info: NDArray[np.float64], coop: NDArray[np.float64],
                 coop_rep: NDArray[np.float64]) -> None:  # pragma: no cover - compiled
    nx, ny = p.shape
    w = info.shape[0]
    for a in range(w):
        x = x0 + a
        if x < 0 or x >= nx:
            continue
        for b in range(w):
            y = y0 + b
            if y < 0 or y >= ny:
                continue
            pv = p[x, y]
            # costs.posteriors
            p_det = p_d * pv + p_f * (1.0 - pv)
            p_miss = 1.0 - p_det
            post1 = p_d * pv / p_det if p_det > 0.0 else pv
            post0 = (1.0 - p_d) * pv / p_miss if p_miss > 0.0 else pv
            # costs.expected_entropy_reduction, then cell_gain_maps' sums
            gain = _entropy_bits(pv) - p_det * _entropy_bits(post1) \
                - (1.0 - p_det) * _entropy_bits(post0)
            gain = max(gain, 0.0)
            info[a, b] = l_e * gain + l_t * ((p_d - p_f) * pv + p_f)
            cv = c * (s_a[x, y] - s_r[x, y])
            coop[a, b] = cv
            coop_rep[a, b] = min(cv, 0.0)


def gain_window(p: NDArray[np.float64], s_a: NDArray[np.float64], s_r: NDArray[np.float64],
                origin: tuple[int, int], w: int, p_d: float, p_f: float, lambda_entropy: float,
                lambda_target: float, coop_weight: float
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """:func:`autonomy.core.costs.cell_gain_maps` on the ``w x w`` window whose cell (0, 0)
    is grid cell ``origin`` of the maps ``p``, ``s_a``, ``s_r`` (nx, ny): ``(info, coop,
    coop_repeat)``, each (w, w), 0 where the window leaves the grid. ``coop_weight`` is
    ``lambda_coop * alpha_coop``. The same arithmetic in the same order, per cell."""
    info, coop, coop_rep = np.zeros((w, w)), np.zeros((w, w)), np.zeros((w, w))
    _gain_window(p, s_a, s_r, int(origin[0]), int(origin[1]), float(p_d), float(p_f),
                 float(lambda_entropy), float(lambda_target), float(coop_weight), info, coop,
                 coop_rep)
    return info, coop, coop_rep


@numba.njit(cache=True)
def _leg_conflicts(q: NDArray[np.int64], table: NDArray[np.bool_], r: int,
                   nn: NDArray[np.int64], ax0: NDArray[np.int64], ay0: NDArray[np.int64],
                   ax1: NDArray[np.int64], ay1: NDArray[np.int64],
                   out: NDArray[np.int64]) -> None:  # pragma: no cover - compiled
    n_peers, n_q = q.shape[0], q.shape[1]
    w = 2 * r + 1
    for c in range(nn.shape[0]):
        mv = ((ax1[c] - ax0[c] + 1) * 3 + (ay1[c] - ay0[c] + 1)) * 9
        count = 0
        for o in range(3):
            m = min(max(nn[c] + o, 0), n_q - 2)
            for p in range(n_peers):
                bx0, by0 = q[p, m, 0], q[p, m, 1]
                rx = ax0[c] - bx0 + r
                ry = ay0[c] - by0 + r
                if 0 <= rx < w and 0 <= ry < w:
                    idx = ((mv + (q[p, m + 1, 0] - bx0 + 1) * 3 + (q[p, m + 1, 1] - by0 + 1))
                           * w + rx) * w + ry
                    if table[idx]:
                        count += 1
        out[c] = count


def leg_conflicts(q: NDArray[np.int64], table: NDArray[np.bool_], r: int,
                  n: NDArray[np.int64], x0: NDArray[np.int64], y0: NDArray[np.int64],
                  x1: NDArray[np.int64], y1: NDArray[np.int64]) -> NDArray[np.int64]:
    """The conflict counts of :meth:`autonomy.core.separation.PeerLegs.conflicts` (integer
    look-ups, so exactly its numpy form's): for each own leg ``(x0, y0) -> (x1, y1)`` at
    depth ``n`` (all (C,) int), how many of the peers' legs ``q[p, m] -> q[p, m + 1]``
    for ``m = n .. n + 2`` (clipped to the plan; ``q`` (P, N + 2, 2)) the table ``table``
    (flat, half-width ``r``, :func:`autonomy.core.separation._conflict_table`) marks as
    passing within the clearance. Returns (C,) int64."""
    def c(a: NDArray) -> NDArray[np.int64]:
        return np.ascontiguousarray(a, dtype=np.int64)

    out = np.zeros(np.shape(x0)[0], dtype=np.int64)
    _leg_conflicts(c(q), np.ascontiguousarray(table), int(r), c(n), c(x0), c(y0), c(x1),
                   c(y1), out)
    return out


@numba.njit(cache=True)
def _leg_csr(l_n: NDArray[np.int64], l_dx: NDArray[np.int64], l_dy: NDArray[np.int64],
             legs: int) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64],
                                 int]:  # pragma: no cover - compiled
    n_l = l_n.shape[0]
    depths = 0
    for c in range(n_l):
        depths = max(depths, l_n[c] + 1)
    # the own legs that count (depth < legs) grouped by start, key (n, dx, dy) with the
    # start at offset (dx, dy) from (ix, iy), in CSR order; reach[n] the farthest offset in
    # an axis at depth n (the planner's: at most n moves of one cell)
    reach = np.zeros(depths, dtype=np.int64)
    big = 0
    for c in range(n_l):
        a = max(abs(l_dx[c]), abs(l_dy[c]))
        reach[l_n[c]] = max(reach[l_n[c]], a)
        big = max(big, a)
    side = 2 * big + 1
    n_key = depths * side * side
    ptr = np.zeros(n_key + 1, dtype=np.int64)
    for c in range(n_l):
        if l_n[c] < legs:
            ptr[(l_n[c] * side + l_dx[c] + big) * side + l_dy[c] + big + 1] += 1
    for k in range(n_key):
        ptr[k + 1] += ptr[k]
    fill = ptr[:-1].copy()
    order = np.empty(ptr[n_key], dtype=np.int64)
    for c in range(n_l):
        if l_n[c] < legs:
            k = (l_n[c] * side + l_dx[c] + big) * side + l_dy[c] + big
            order[fill[k]] = c
            fill[k] += 1
    return ptr, order, reach, big


def leg_csr(l_n: NDArray[np.int64], l_dx: NDArray[np.int64], l_dy: NDArray[np.int64],
            legs: int) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], int]:
    """The planner's unique legs (depth ``l_n``, start offset ``(l_dx, l_dy)``, (L,)) at depths
    below ``legs``, grouped by start for :func:`add_peer_terms`: ``(ptr, order, reach,
    big)`` -- key ``(n * side + dx + big) * side + dy + big`` (``side = 2 big + 1``, ``big``
    the farthest offset in an axis) holds legs ``order[ptr[key] .. ptr[key + 1]]``;
    ``reach[n]`` the farthest offset at depth n. Depends on the sequences' table only, so
    the planner builds it once per table (read-only arrays)."""
    ptr, order, reach, big = _leg_csr(np.ascontiguousarray(l_n, dtype=np.int64),
                                      np.ascontiguousarray(l_dx, dtype=np.int64),
                                      np.ascontiguousarray(l_dy, dtype=np.int64), int(legs))
    for a in (ptr, order, reach):
        a.setflags(write=False)
    return ptr, order, reach, int(big)


@numba.njit(inline="always")
def _window_hits(n: int, cx: int, cy: int, mb: int, e: int, r_near: int,
                 ptr: NDArray[np.int64], order: NDArray[np.int64], l_h2: NDArray[np.int64],
                 dirs: NDArray[np.int64], table: NDArray[np.bool_], r: int, side: int,
                 big: int, hits: NDArray[np.int64]) -> int:
    """The own legs at depth ``n`` (of :func:`leg_csr`'s ``ptr``, ``order``; reach ``e``)
    that a peer leg from ``(cx, cy)`` moving ``mb`` conflicts with, by the conflict ``table``
    (half-width ``r``) over the starts within ``r_near`` of it, into ``hits``; their number."""
    w = 2 * r + 1
    n_hit = 0
    for dx in range(max(-e, cx - r_near), min(e, cx + r_near) + 1):
        for dy in range(max(-e, cy - r_near), min(e, cy + r_near) + 1):
            k = (n * side + dx + big) * side + dy + big
            for j in range(ptr[k], ptr[k + 1]):
                c = order[j]
                mv = ((dirs[l_h2[c], 0] + 1) * 3 + (dirs[l_h2[c], 1] + 1)) * 9
                if table[((mv + mb) * w + dx - cx + r) * w + dy - cy + r]:
                    hits[n_hit] = c
                    n_hit += 1
    return n_hit


@numba.njit(cache=True)
def _conflict_lists(table: NDArray[np.bool_], r: int, r_near: int, l_h2: NDArray[np.int64],
                    dirs: NDArray[np.int64], ptr: NDArray[np.int64], order: NDArray[np.int64],
                    reach: NDArray[np.int64], big: int, legs: int
                    ) -> tuple[NDArray[np.int64], NDArray[np.int64],
                               int]:  # pragma: no cover - compiled
    depths = min(reach.shape[0], legs)
    side = 2 * big + 1
    ext = 0
    for n in range(depths):
        ext = max(ext, reach[n] + r_near)
    span = 2 * ext + 1
    n_keys = depths * span * span * 9
    lptr = np.zeros(n_keys + 1, dtype=np.int64)
    hits = np.empty(order.shape[0], dtype=np.int64)
    for n in range(depths):
        for cx in range(-ext, ext + 1):
            for cy in range(-ext, ext + 1):
                for mb in range(9):
                    key = ((n * span + cx + ext) * span + cy + ext) * 9 + mb
                    lptr[key + 1] = _window_hits(n, cx, cy, mb, reach[n], r_near, ptr, order,
                                                 l_h2, dirs, table, r, side, big, hits)
    for k in range(n_keys):
        lptr[k + 1] += lptr[k]
    lorder = np.empty(lptr[n_keys], dtype=np.int64)
    for n in range(depths):
        for cx in range(-ext, ext + 1):
            for cy in range(-ext, ext + 1):
                for mb in range(9):
                    key = ((n * span + cx + ext) * span + cy + ext) * 9 + mb
                    got = _window_hits(n, cx, cy, mb, reach[n], r_near, ptr, order, l_h2, dirs,
                                       table, r, side, big, hits)
                    lorder[lptr[key]:lptr[key] + got] = hits[:got]
    return lptr, lorder, ext


def conflict_lists(table: NDArray[np.bool_], r: int, r_near: int, l_h2: NDArray[np.int64],
                   dirs: NDArray[np.int64],
                   csr: tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], int],
                   legs: int) -> tuple[NDArray[np.int64], NDArray[np.int64], int]:
    """For :func:`add_peer_terms`: which own legs (of :func:`leg_csr`'s ``csr``, headings
    after the move ``l_h2``) each peer leg conflicts with, by the peer leg's depth ``n``,
    start ``(cx, cy)`` relative to the UAV's cell and move ``mb`` (``3 (dx + 1) + dy + 1``):
    ``(lptr, lorder, ext)``, key ``((n * span + cx + ext) * span + cy + ext) * 9 + mb``
    (``span = 2 ext + 1``; farther starts conflict with none) holding the legs
    ``lorder[lptr[key] .. lptr[key + 1]]`` -- the window scan of the conflict ``table`` (half-
    width ``r``; no conflict past ``r_near``) done once per table, not per decision. Read-only
    arrays."""
    ptr, order, reach, big = csr
    lptr, lorder, ext = _conflict_lists(table, int(r), int(r_near),
                                        np.ascontiguousarray(l_h2, dtype=np.int64),
                                        np.ascontiguousarray(dirs, dtype=np.int64), ptr, order,
                                        reach, int(big), int(legs))
    for a in (lptr, lorder):
        a.setflags(write=False)
    return lptr, lorder, int(ext)


@numba.njit(cache=True)
def _combo_conflicts(q: NDArray[np.int64], table: NDArray[np.bool_], r: int, r_near: int,
                     ix: int, iy: int, l_h2: NDArray[np.int64], dirs: NDArray[np.int64],
                     u_n: NDArray[np.int64], u_to_l: NDArray[np.int64], legs: int,
                     ptr: NDArray[np.int64], order: NDArray[np.int64],
                     reach: NDArray[np.int64], big: int, lptr: NDArray[np.int64],
                     lorder: NDArray[np.int64], ext: int, out: NDArray[np.int64]
                     ) -> None:  # pragma: no cover - compiled
    n_peers, n_q = q.shape[0], q.shape[1]
    n_l = l_h2.shape[0]
    depths = reach.shape[0]
    side = 2 * big + 1
    hits = np.empty(order.shape[0], dtype=np.int64)
    # each peer leg _leg_conflicts pairs with own depth n (m = clip(n + o, 0, n_q - 2),
    # o = 0 .. 2), against the own legs whose start lies within r_near in each axis of the
    # peer leg's (farther ones, inside the table's window or not, never conflict): the
    # look-ups of its window test that can count
    per_leg = np.zeros(n_l, dtype=np.int64)
    # with the lists (ext >= 0): the legs each peer leg conflicts with, looked up
    span = 2 * ext + 1
    for n in range(min(depths, legs)):
        for o in range(3):
            m = min(max(n + o, 0), n_q - 2)
            for p in range(n_peers):
                bx0, by0 = q[p, m, 0], q[p, m, 1]
                mx, my = q[p, m + 1, 0] - bx0, q[p, m + 1, 1] - by0
                mb = (mx + 1) * 3 + (my + 1)
                cx, cy = bx0 - ix, by0 - iy
                if ext >= 0 and abs(mx) <= 1 and abs(my) <= 1:
                    if abs(cx) > ext or abs(cy) > ext:
                        continue  # farther than every own leg's reach: no conflict
                    key = ((n * span + cx + ext) * span + cy + ext) * 9 + mb
                    for j in range(lptr[key], lptr[key + 1]):
                        per_leg[lorder[j]] += 1
                    continue
                got = _window_hits(n, cx, cy, mb, reach[n], r_near, ptr, order, l_h2, dirs,
                                   table, r, side, big, hits)
                for j in range(got):
                    per_leg[hits[j]] += 1
    for u in range(u_n.shape[0]):
        out[u] = per_leg[u_to_l[u]] if u_n[u] < legs else 0


@numba.njit(cache=True)
def _add_peer_terms(v: NDArray[np.float64], idx: NDArray[np.int64],
                    comp_idx: NDArray[np.int64], with_comp: bool, iu: NDArray[np.int64],
                    pen: NDArray[np.float64], w_comp: float, q: NDArray[np.int64],
                    table: NDArray[np.bool_], r: int, r_near: int, ix: int, iy: int,
                    ptr: NDArray[np.int64], order: NDArray[np.int64],
                    reach: NDArray[np.int64], big: int,
                    l_h2: NDArray[np.int64], dirs: NDArray[np.int64], u_n: NDArray[np.int64],
                    u_to_l: NDArray[np.int64], legs: int, penalty: float,
                    fill: bool, gain: NDArray[np.float64], win: NDArray[np.int64],
                    want_best: bool, d: NDArray[np.float64], lptr: NDArray[np.int64],
                    lorder: NDArray[np.int64], ext: int, tree: bool
                    ) -> tuple[int, float]:  # pragma: no cover - compiled
    n_r, n_h = v.shape
    n_u = u_n.shape[0]
    # per combo: the competition term (0 where it is not near) and the conflicts' penalty
    comp_u = np.zeros(n_u)
    if with_comp:
        for c in range(iu.shape[0]):
            comp_u[iu[c]] = w_comp * pen[c]
    hit = False
    pen_u = np.zeros(n_u)
    if q.shape[0] > 0:
        conf = np.zeros(n_u, dtype=np.int64)
        _combo_conflicts(q, table, r, r_near, ix, iy, l_h2, dirs, u_n, u_to_l, legs, ptr,
                         order, reach, big, lptr, lorder, ext, conf)
        for u in range(n_u):
            if conf[u] != 0:
                hit = True
            pen_u[u] = penalty * conf[u]
    # one pass, the numpy form's two operations per step in its order: + comp, then
    # - penalty * conflicts unless there are none (subtracting 0.0 would leave v as it is);
    # with fill, each step's value is first read from the gains (the planner's gather)
    if not (fill or with_comp or hit):
        return _best_sequence(v, d) if want_best else (-1, 0.0)
    if tree:  # the best from the prefixes' shared sums (v is left as it is)
        return _prefix_best(gain, win, comp_idx, with_comp, comp_u, hit, pen_u, idx, d)
    # and with want_best, each sequence's discounted sum as _best_sequence adds it
    b, best = -1, 0.0
    for a in range(n_r):
        s = idx[a]
        acc = 0.0
        for n in range(n_h):
            u = comp_idx[s, n]
            x = gain[win[s, n]] if fill else v[a, n]
            if with_comp:
                x = x + comp_u[u]
            if hit:
                x = x - pen_u[u]
            v[a, n] = x
            if want_best:
                acc = 0.0 + d[0] * x if n == 0 else acc + d[n] * x
        if want_best and (a == 0 or acc > best):
            b, best = a, acc
    return b, best


# add_peer_terms's stand-ins for "no competition" and "no legs", of the types the planner
# hands it (the conflict table is read-only there): one compiled form serves both
_NO_INTS = np.zeros(0, dtype=np.int64)
_NO_FLOATS = np.zeros(0)
_NO_LEGS = np.zeros((0, 2, 2), dtype=np.int64)
_NO_TABLE = np.zeros(1, dtype=np.bool_)
_NO_TABLE.setflags(write=False)
_NO_CSR = (np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64),
           np.zeros(0, dtype=np.int64), 0)
for _a in _NO_CSR[:3]:
    _a.setflags(write=False)
# "no discounts" read-only, as the planner's are; "no conflict lists" likewise
_NO_DISCOUNTS = np.zeros(0)
_NO_DISCOUNTS.setflags(write=False)
_NO_LISTS = (np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64), -1)
for _a in _NO_LISTS[:2]:
    _a.setflags(write=False)
# and for "no fill" (the planner's sequence tables are read-only)
_NO_FILL = (np.zeros(1), np.zeros((1, 1), dtype=np.int64))
_NO_FILL[1].setflags(write=False)


def add_peer_terms(v: NDArray[np.float64], idx: NDArray[np.int64],
                   comp_idx: NDArray[np.int64], comp: tuple[NDArray[np.int64],
                                                           NDArray[np.float64], float] | None,
                   legs: tuple[NDArray[np.int64], NDArray[np.bool_], int, int] | None,
                   ix: int, iy: int, l_n: NDArray[np.int64], l_dx: NDArray[np.int64],
                   l_dy: NDArray[np.int64], l_h2: NDArray[np.int64], dirs: NDArray[np.int64],
                   u_n: NDArray[np.int64], u_to_l: NDArray[np.int64], n_legs: int,
                   penalty: float,
                   csr: tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], int]
                   | None = None,
                   fill: tuple[NDArray[np.float64], NDArray[np.int64]] | None = None,
                   discounts: NDArray[np.float64] | None = None,
                   lists: tuple[NDArray[np.int64], NDArray[np.int64], int] | None = None
                   ) -> tuple[int, float] | None:
    """The planner's peer terms added to the step values ``v`` (R, N) float64, in place, of
    the sequences ``idx`` (R,) whose steps are the unique combos ``comp_idx[idx]`` (S, N):
    with ``comp = (iu, pen, w)``, ``v + comp_u[ci]`` where ``comp_u`` (U,) is ``w * pen`` at
    the combos ``iu`` (:func:`competition_penalties`) and 0 elsewhere; then, with ``legs =
    (q, table, r, r_near)`` (:class:`autonomy.core.separation.PeerLegs`'s cells and
    :meth:`~autonomy.core.separation.PeerLegs.table`), ``v - penalty * conf_u[ci]`` where
    ``conf_u`` (U,) counts the conflicts of the unique legs from start cell ``(ix, iy)`` (leg
    ``l`` at depth ``l_n[l]`` from cell offset ``(l_dx, l_dy)`` along heading ``l_h2``, one
    move of ``dirs`` (8, 2); :func:`leg_conflicts`) handed to the combos (``u_to_l`` (U,)),
    0 at depths ``u_n >= n_legs``; skipped when all are 0. ``csr``: :func:`leg_csr` of
    ``(l_n, l_dx, l_dy, n_legs)`` if the caller keeps it (built here otherwise). ``fill =
    (gain, win)``: ``v``'s values are first set to ``gain[win[idx]]`` (``gain`` (G,)
    float64, ``win`` (S, N) int64 ids into it) in the same pass, so ``v`` may come
    uninitialised (``np.empty``). The planner's numpy form's values, to the bit.
    ``discounts`` (N,): also the best sequence of the new ``v``, ``(b, value)`` as
    :func:`best_sequence` gives it, from the same pass (None otherwise). ``lists``:
    :func:`conflict_lists` of ``legs``'s table and ``csr`` if the caller keeps them (the
    conflicts are then looked up rather than scanned for; the same counts)."""
    if fill is not None and (fill[0].ndim != 1 or fill[1].shape != comp_idx.shape
                             or v.shape != (idx.shape[0], comp_idx.shape[1])):
        raise ValueError(f"add_peer_terms: fill needs gains (G,) and ids of comp_idx's shape "
                         f"{comp_idx.shape} into v {(idx.shape[0], comp_idx.shape[1])}; got "
                         f"{fill[0].shape}, {fill[1].shape}, v {v.shape}")
    iu, pen, w = comp if comp is not None else (_NO_INTS, _NO_FLOATS, 0.0)
    q, table, r, r_near = legs if legs is not None else (_NO_LEGS, _NO_TABLE, 0, 0)
    if legs is None:
        ptr, order, reach, big = _NO_CSR
    else:
        ptr, order, reach, big = csr if csr is not None else leg_csr(l_n, l_dx, l_dy, n_legs)
    if v.shape[0] == 0 and discounts is not None:
        raise ValueError("add_peer_terms: no sequence to choose from")
    lptr, lorder, ext = lists if lists is not None and legs is not None else _NO_LISTS
    b, best = _add_peer_terms(v, idx, comp_idx, comp is not None, iu, pen, float(w), q, table,
                              int(r), int(r_near), int(ix), int(iy), ptr, order, reach,
                              int(big), l_h2, dirs, u_n, u_to_l, int(n_legs), float(penalty),
                              fill is not None, *(fill if fill is not None else _NO_FILL),
                              discounts is not None,
                              _NO_DISCOUNTS if discounts is None else discounts, lptr,
                              lorder, int(ext), False)
    return None if discounts is None else (int(b), float(best))


@numba.njit(cache=True)
def _near_peer_terms(st: NDArray[np.int64], after: NDArray[np.int64], lens: NDArray[np.int64],
                     nx: int, ny: int, x0: int, y0: int, offs: NDArray[np.int64],
                     info: NDArray[np.float64], coop: NDArray[np.float64],
                     coop_rep: NDArray[np.float64], ix: int, iy: int, cell_m: float,
                     n_h: int, apf_range_m: float, locality: bool,
                     info_out: NDArray[np.float64], coop_new: NDArray[np.float64],
                     center: NDArray[np.bool_], feels: NDArray[np.bool_]
                     ) -> None:  # pragma: no cover - compiled
    w = info.shape[0]
    seen = np.zeros((w, w), dtype=np.bool_)
    _claimed(st, after, lens, nx, ny, x0, y0, offs, seen, center)
    for a in range(w):
        for b in range(w):
            info_out[a, b] = 0.0 if seen[a, b] else info[a, b]
            coop_new[a, b] = coop_rep[a, b] if center[a, b] else coop[a, b]
    sx, sy = ix * cell_m, iy * cell_m
    r2 = np.sqrt(2.0)
    n_p = st.shape[0]
    for p in range(n_p):
        f = False
        if locality:
            for n in range(n_h):
                lim = apf_range_m + (n * r2 + 1e-6) * cell_m
                d = np.hypot(st[p, n + 1, 0] * cell_m - sx, st[p, n + 1, 1] * cell_m - sy)
                if d <= lim:
                    f = True
        else:
            near = apf_range_m + 2.0 * n_h * 1.5 * cell_m
            f = np.hypot(float(st[p, 1, 0] - ix), float(st[p, 1, 1] - iy)) * cell_m <= near
        feels[p] = f


@numba.njit(cache=True)
def _legs_near(cells: NDArray[np.int64], ix: int, iy: int, clear_cells: float,
               keep: NDArray[np.bool_]) -> None:  # pragma: no cover - compiled
    r2 = np.sqrt(2.0)
    for p in range(cells.shape[0]):
        k = False
        for m in range(cells.shape[1] - 1):
            reach = (max(m, 1) + 1) * r2 + clear_cells + 1e-9
            d0 = np.hypot(float(cells[p, m, 0] - ix), float(cells[p, m, 1] - iy))
            d1 = np.hypot(float(cells[p, m + 1, 0] - ix), float(cells[p, m + 1, 1] - iy))
            if min(d0, d1) <= reach:
                k = True
        keep[p] = k


def legs_near(cells: NDArray[np.int64], at: tuple[int, int],
              clear_cells: float) -> NDArray[np.bool_]:
    """Which peers' legs can come within ``clear_cells`` of a UAV's legs from cell ``at``
    (``cells`` (P, N + 2, >= 2) int, the peers' planned cells at steps k-1 .. k+N): peer leg
    ``m`` (cells m -> m + 1) meets own legs n >= max(m - 1, 0), which lie within max(m, 1)
    moves of ``at`` (a move is at most sqrt 2 cells), so it can only come within the
    clearance if an end of it is within ``(max(m, 1) + 1) sqrt 2 + clear_cells``. (P,)."""
    keep = np.zeros(cells.shape[0], dtype=np.bool_)
    _legs_near(np.ascontiguousarray(cells, dtype=np.int64), int(at[0]), int(at[1]),
               float(clear_cells), keep)
    return keep


@numba.njit(cache=True)
def _near_rows(ids: NDArray[np.int64], lens: NDArray[np.int64], tracks: NDArray[np.int64],
               uav: int, ix: int, iy: int, reach: float, locality: bool,
               rows: NDArray[np.int64]) -> int:  # pragma: no cover - compiled
    n = 0
    for p in range(ids.shape[0]):
        if ids[p] == uav:
            continue
        if locality:
            x0 = x1 = tracks[p, 0, 0]
            y0 = y1 = tracks[p, 0, 1]
            for m in range(1, lens[p] + 1):
                x0, x1 = min(x0, tracks[p, m, 0]), max(x1, tracks[p, m, 0])
                y0, y1 = min(y0, tracks[p, m, 1]), max(y1, tracks[p, m, 1])
            if not (x0 - reach <= ix <= x1 + reach and y0 - reach <= iy <= y1 + reach):
                continue
        rows[n] = p
        n += 1
    return n


def near_rows(ids: NDArray[np.int64], lens: NDArray[np.int64], tracks: NDArray[np.int64],
              uav: int, at: tuple[int, int], reach_cells: float,
              locality: bool) -> NDArray[np.int64]:
    """The rows of a peer table (``ids`` (P,) UAV ids, ``lens`` (P,) moves per plan,
    ``tracks`` (P, L + 1, 3) the plans' states, :class:`autonomy.core.planner.PeerTable`)
    that a decision of ``uav`` at cell ``at`` weighs, in the table's order: every row but
    ``uav``'s own, and with ``locality`` only those whose plan's bounding box (its states
    ``tracks[p, :lens[p] + 1]``) comes within ``reach_cells`` of ``at`` in both axes -- the
    rule of :func:`autonomy.core.planner.near_peer_plans`. (R,) int64."""
    rows = np.empty(ids.shape[0], dtype=np.int64)
    n = _near_rows(ids, lens, tracks, int(uav), int(at[0]), int(at[1]), float(reach_cells),
                   bool(locality), rows)
    return rows[:n]


@numba.njit(cache=True)
def _peer_context(ids: NDArray[np.int64], steps: NDArray[np.int64], lens: NDArray[np.int64],
                  tracks: NDArray[np.int64], rows: NDArray[np.int64], uav: int, k: int,
                  nx: int, ny: int, x0: int, y0: int, offs: NDArray[np.int64],
                  info: NDArray[np.float64], coop: NDArray[np.float64],
                  coop_rep: NDArray[np.float64], ix: int, iy: int, cell_m: float, n_h: int,
                  apf_range_m: float, locality: bool, clear_cells: float
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_],
                             NDArray[np.int64], NDArray[np.int64], NDArray[np.float64],
                             NDArray[np.int64]]:  # pragma: no cover - compiled
    n_p = rows.shape[0]
    st = np.empty((n_p, n_h + 2, 3), dtype=np.int64)
    after = np.empty((n_p, n_h + 2), dtype=np.int64)
    ln = np.empty(n_p, dtype=np.int64)
    for a in range(n_p):
        p = rows[a]
        ln[a] = lens[p]
        for m in range(n_h + 2):
            t = k + m - 1 - steps[p]
            after[a, m] = t
            ti = min(max(t, 0), lens[p])
            for c in range(3):
                st[a, m, c] = tracks[p, ti, c]
    w = info.shape[0]
    info_out, coop_new = np.empty((w, w)), np.empty((w, w))
    center = np.zeros((w, w), dtype=np.bool_)
    feels = np.zeros(n_p, dtype=np.bool_)
    _near_peer_terms(st, after, ln, nx, ny, x0, y0, offs, info, coop, coop_rep, ix, iy,
                     cell_m, n_h, apf_range_m, locality, info_out, coop_new, center, feels)
    n_f = 0
    for a in range(n_p):
        if feels[a]:
            n_f += 1
    peer_cells = np.empty((n_f, n_h, 2), dtype=np.int64)
    peer_h = np.empty((n_f, n_h), dtype=np.int64)
    side = np.empty(n_f)
    f = 0
    for a in range(n_p):
        if not feels[a]:
            continue
        for m in range(n_h):
            peer_cells[f, m, 0] = st[a, m + 1, 0]
            peer_cells[f, m, 1] = st[a, m + 1, 1]
            peer_h[f, m] = st[a, m + 1, 2]
        side[f] = 1.0 if uav < ids[rows[a]] else -1.0
        f += 1
    keep = np.zeros(n_p, dtype=np.bool_)
    if clear_cells > 0:
        _legs_near(st, ix, iy, clear_cells, keep)
    n_q = 0
    for a in range(n_p):
        if keep[a]:
            n_q += 1
    q = np.empty((n_q, n_h + 2, 2), dtype=np.int64)
    c = 0
    for a in range(n_p):
        if keep[a]:
            for m in range(n_h + 2):
                q[c, m, 0] = st[a, m, 0]
                q[c, m, 1] = st[a, m, 1]
            c += 1
    return info_out, coop_new, center, peer_cells, peer_h, side, q


def peer_context(ids: NDArray[np.int64], steps: NDArray[np.int64], lens: NDArray[np.int64],
                 tracks: NDArray[np.int64], rows: NDArray[np.int64], uav: int, k: int,
                 shape: tuple[int, int], x0: int, y0: int, offs: NDArray[np.int64],
                 info: NDArray[np.float64], coop: NDArray[np.float64],
                 coop_rep: NDArray[np.float64], at: tuple[int, int], cell_m: float, n_h: int,
                 apf_range_m: float, locality: bool, clear_cells: float
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_],
                            NDArray[np.int64], NDArray[np.int64], NDArray[np.float64],
                            NDArray[np.int64]]:
    """The planner's near-peer set-up at decision step ``k`` in one call, from the peer
    table's ``rows`` (:func:`near_rows`; ``ids``, ``steps``, ``lens``, ``tracks`` as there)
    around the UAV's start cell ``at``: each row's planned states at steps k-1 .. k+N,
    ``tracks[p, clip(k + m - 1 - steps[p], 0, lens[p])]`` (``st`` (R, N + 2, 3)), and from
    them

    * ``info_out``, ``coop_new``, ``center`` (w, w): the window's gain maps ``info``,
      ``coop``, ``coop_rep`` (w, w; cell (0, 0) is grid cell ``(x0, y0)``) with the cells the
      peers' footprints claim (:func:`claimed_cells`) set to 0 in ``info``, the cells they fly
      over taking ``coop_rep``'s value in ``coop``, and those cells;
    * ``peer_cells`` (F, N, 2) int and ``peer_h`` (F, N): the planned cells and headings
      at steps k+1 .. k+N of the F rows that can feel the competition force (``locality``:
      some planned position at depth n within ``apf_range_m + (n sqrt 2 + 1e-6) cell_m`` of
      the start; else the loose all-peers test, the position at k+1 within ``apf_range_m + 3
      N cell_m``), and ``side`` (F,) their same-cell tie-break (+1 where ``uav`` is the lower
      id, else -1);
    * ``q`` (Q, N + 2, 2): the planned cells of the rows whose legs can come within
      ``clear_cells`` (:func:`legs_near`; none when ``clear_cells <= 0``).

    Boolean marks, integer copies and the planner's numpy expressions in their order, so
    the same values as its numpy forms (``tests/autonomy/core/test_kernels.py``)."""
    def c(a: NDArray) -> NDArray[np.int64]:
        return np.ascontiguousarray(a, dtype=np.int64)

    return _peer_context(c(ids), c(steps), c(lens), c(tracks), c(rows), int(uav), int(k),
                         int(shape[0]), int(shape[1]), int(x0), int(y0), c(offs),
                         np.ascontiguousarray(info, dtype=np.float64),
                         np.ascontiguousarray(coop, dtype=np.float64),
                         np.ascontiguousarray(coop_rep, dtype=np.float64), int(at[0]),
                         int(at[1]), float(cell_m), int(n_h), float(apf_range_m),
                         bool(locality), float(clear_cells))


@numba.njit(cache=True)
def _viable_rows(viable: NDArray[np.bool_], win_v: NDArray[np.int64],
                 out: NDArray[np.int64]) -> int:  # pragma: no cover - compiled
    every = True
    for c in range(viable.shape[0]):
        if not viable[c]:
            every = False
            break
    if every:
        return -1
    n = 0
    for s in range(win_v.shape[0]):
        ok = True
        for j in range(win_v.shape[1]):
            if not viable[win_v[s, j]]:
                ok = False
                break
        if ok:
            out[n] = s
            n += 1
    return n


def viable_rows(viable: NDArray[np.bool_], win_v: NDArray[np.int64]) -> NDArray[np.int64] | None:
    """The sequences whose every state is viable: ``np.flatnonzero(viable[win_v].all(axis=1))``
    (``viable`` (W,) bool, ``win_v`` (S, N) ids into it), or None when every entry of
    ``viable`` is true (then every sequence is)."""
    out = np.empty(win_v.shape[0], dtype=np.int64)
    n = _viable_rows(np.ascontiguousarray(viable, dtype=np.bool_),
                     np.ascontiguousarray(win_v, dtype=np.int64), out)
    if n < 0:
        return None
    rows = out[:n]
    rows.setflags(write=False)  # as the planner's "every row": one compiled form downstream
    return rows


@numba.njit(cache=True)
def _best_sequence(v: NDArray[np.float64], d: NDArray[np.float64]
                   ) -> tuple[int, float]:  # pragma: no cover - compiled
    n_seq, n_h = v.shape
    b, best = 0, 0.0
    for i in range(n_seq):
        acc = 0.0 + d[0] * v[i, 0]
        for j in range(1, n_h):
            acc = acc + d[j] * v[i, j]
        if i == 0 or acc > best:
            b, best = i, acc
    return b, best


def best_sequence(v: NDArray[np.float64], d: NDArray[np.float64]) -> tuple[int, float]:
    """The best of the sequences' discounted sums: ``score = d[0] v[:, 0] + d[1] v[:, 1] +
    ...`` added in depth order (as the beam adds them), ``(b, score[b])`` with ``b`` the first
    maximum (``np.argmax``). ``v`` (S, N) float64, S >= 1; ``d`` (N,) the discounts (the
    planner's, read-only, or any)."""
    b, best = _best_sequence(np.ascontiguousarray(v, dtype=np.float64),
                             np.ascontiguousarray(d, dtype=np.float64))
    return int(b), float(best)


@numba.njit(cache=True)
def _prefix_best(gain: NDArray[np.float64], win: NDArray[np.int64], comp_idx: NDArray[np.int64],
                 with_comp: bool, comp_u: NDArray[np.float64], hit: bool,
                 pen_u: NDArray[np.float64], idx: NDArray[np.int64], d: NDArray[np.float64]
                 ) -> tuple[int, float]:  # pragma: no cover - compiled
    """The best of the sequences ``idx`` whose step values are ``gain[win[s, n]]`` (``+
    comp_u[comp_idx[s, n]]`` with ``with_comp``, ``- pen_u[..]`` with ``hit``) when ``win``
    and ``comp_idx`` (S, N) are a prefix table: all S = 3^N sequences in the order of their
    moves (the last varies fastest), step n's ids set by the first n + 1 moves (the
    planner's sequence tables). The discounted sum of each prefix of n + 1 moves (block ``j``
    of 3^(N-1-n) rows, read at its first row ``j 3^(N-1-n)``) is then added once and shared
    by its rows: 3 + 9 + .. + 3^N steps instead of N 3^N, each sum by the same operations
    in the same order as the row-by-row pass (``0.0 + d[0] x``, then ``+ d[n] x``), so the
    same bits, and the first of the best in ``idx``'s order. ``(b, value)``, ``b`` indexing
    ``idx``."""
    n_s, n_h = win.shape
    prev = np.zeros(1)
    block = n_s
    width = 1
    for n in range(n_h):
        block //= 3
        width *= 3
        cur = np.empty(width)
        for j in range(width):
            s = j * block
            x = gain[win[s, n]]
            if with_comp:
                x = x + comp_u[comp_idx[s, n]]
            if hit:
                x = x - pen_u[comp_idx[s, n]]
            cur[j] = 0.0 + d[0] * x if n == 0 else prev[j // 3] + d[n] * x
        prev = cur
    b, best = -1, 0.0
    for a in range(idx.shape[0]):
        val = prev[idx[a]]
        if a == 0 or val > best:
            b, best = a, val
    return b, best


@numba.njit(cache=True)
def _best_gathered(gain: NDArray[np.float64], fc: NDArray[np.int64], rows: NDArray[np.int64],
                   d: NDArray[np.float64], tree: bool) -> tuple[int, float]:  # pragma: no cover
    if tree:
        return _prefix_best(gain, fc, fc, False, gain, False, gain, rows, d)
    n_h = fc.shape[1]
    b, best = 0, 0.0
    for i in range(rows.shape[0]):
        r = fc[rows[i]]
        acc = 0.0 + d[0] * gain[r[0]]
        for j in range(1, n_h):
            acc = acc + d[j] * gain[r[j]]
        if i == 0 or acc > best:
            b, best = i, acc
    return b, best


def best_gathered(gain: NDArray[np.float64], fc: NDArray[np.int64], rows: NDArray[np.int64],
                  d: NDArray[np.float64], tree: bool = False) -> tuple[int, float]:
    """:func:`best_sequence` of ``v = gain[fc[rows]]`` without making ``v``: ``gain`` (G,)
    the step values, ``fc`` (S, N) each sequence's value ids, ``rows`` (R,) the sequences to
    weigh (R >= 1). ``b`` indexes ``rows``. ``tree``: ``fc`` is a prefix table of all 3^N
    sequences (the planner's; :func:`_prefix_best`), whose prefixes' sums are shared (the
    same result)."""
    fc = np.ascontiguousarray(fc, dtype=np.int64)
    if tree and fc.shape[0] != 3 ** fc.shape[1]:
        raise ValueError(f"best_gathered: a prefix table has 3^N rows; got {fc.shape}")
    b, best = _best_gathered(np.ascontiguousarray(gain, dtype=np.float64), fc,
                             np.ascontiguousarray(rows, dtype=np.int64),
                             np.ascontiguousarray(d, dtype=np.float64), bool(tree))
    return int(b), float(best)


def _read_only(a: NDArray) -> NDArray:
    """A read-only copy of ``a``: numba compiles a separate form for read-only arrays, and
    the planner hands its cached tables and peer tables over read-only."""
    out = np.array(a)
    out.setflags(write=False)
    return out


def warm_up(part: int | None = None) -> None:
    """Compile (or load from the disk cache) every loop here now, on tiny arrays of the types
    the search core hands them (read-only where its cached tables are): the first call in a
    process otherwise pays numba's start-up (~1 s from the cache; ~14 CPU s to compile
    after an install or a change to this file, whose contents key the cache) inside a
    decision step. ``part`` 0 or 1: only the map's and the looks' loops, or only the peers'
    (two processes can build the cache at once; None: both)."""
    if part in (None, 0):
        _warm_maps()
    if part in (None, 1):
        _warm_peers()


def _warm_maps() -> None:
    ro = _read_only
    h = ro(np.array([0.25, 0.5, 0.25]))
    separable_reflect(np.ones((1, 2, 2)), h)
    predict_spreads(np.ones((1, 2, 2)), h)
    predict_clipped(np.ones((2, 2)), h, 0.0, 1.0)
    spread8(np.ones((2, 2)), 0.5, 0.1)
    finish_planner_map(np.ones((2, 2)), np.ones((2, 2)), 0.0, 1.0)
    finish_planner_map(np.ones((2, 2)), np.ones((2, 2)), 0.0, 1.0, np.ones((2, 2)),
                       np.zeros((2, 2), dtype=np.int64), 0.5, 0)
    release_spread8(np.ones((2, 2)), np.zeros((2, 2), dtype=np.int64), 1, 0, 0.5, 0.5, 0.1)
    convolve_reflect(np.ones((1, 2, 2)), ro(np.full((3, 3), 1.0 / 9.0)))
    looked_cells(np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.bool_))
    z = np.zeros(1, dtype=np.int64)
    no = np.zeros(1, dtype=np.bool_)
    look_factors(z, no, 1, 1.0, -1.0)
    fold_looked_cells(z, z + 1, z.copy(), np.full(1, 0.5), np.ones(1), np.zeros(1), z.copy(),
                      z.copy(), 0, -0.1, -2.3, -3.0, -0.05, 1e-6, 1.0 - 1e-6, 0.5, 1.0)
    first_bad_look(z, z, z, 0, 1, 1)
    _, kf, ff, gf = looked_factors(z, np.full(1, 0.5))
    fold_spreads(np.ones((1, 1)), np.ones(1), np.ones(1), kf, ff, gf, np.ones((1, 1)),
                 np.zeros(1))
    in_look_order(z, z, z, z, no)
    gain_window(np.full((2, 2), 0.5), np.ones((2, 2)), np.ones((2, 2)), (0, 0), 3, 0.9, 0.1,
                1.0, 1.0, 1.0)
    # the planner's discounts, tables and rows (viable_rows's, or all of them) are read-only
    disc = ro(np.ones(1))
    viable_rows(np.ones(1, dtype=np.bool_), ro(np.zeros((1, 1), dtype=np.int64)))
    best_sequence(np.zeros((1, 1)), disc)
    best_gathered(np.zeros(1), ro(np.zeros((1, 1), dtype=np.int64)),
                  ro(np.zeros(1, dtype=np.int64)), disc)
    # the separation's table is read-only; its depths are too from an array (the agent's
    # near peers), not from a scalar (the beam)
    for depths in (np.zeros(0, dtype=np.int64), ro(np.zeros(0, dtype=np.int64))):
        leg_conflicts(np.zeros((1, 3, 2), dtype=np.int64), _NO_TABLE, 0, depths,
                      *(np.zeros(0, dtype=np.int64),) * 4)
    units = np.eye(8, 2)
    competition_forces(np.zeros((1, 2)), np.zeros(1, dtype=np.int64),
                       np.zeros(1, dtype=np.int64), np.ones((1, 1, 2)),
                       np.zeros((1, 1), dtype=np.int64), np.ones(1), units, 10.0, 0.1, 0.5,
                       45.0, 1.0, 2.0)
    claimed_cells(np.zeros((1, 3, 3), dtype=np.int64), np.zeros((1, 3), dtype=np.int64),
                  np.ones(1, dtype=np.int64), (2, 2), 0, 0, 2, np.zeros((1, 2), dtype=np.int64))


def _warm_peers() -> None:
    ro = _read_only
    units = np.eye(8, 2)
    z1 = np.zeros(1, dtype=np.int64)
    z2 = np.zeros((2, 2))
    ro1 = ro(z1)
    legs_near(np.zeros((1, 3, 2), dtype=np.int64), (0, 0), 1.0)
    # the planner's sequence tables and rows are read-only; a conflict table of half-width 0
    # (81 move pairs), so that the one leg these zeros make reads inside it
    for legs in (None, (np.zeros((1, 3, 2), dtype=np.int64), ro(np.zeros(81, dtype=bool)), 0,
                        0)):
        add_peer_terms(np.zeros((1, 1)), ro1, ro(np.zeros((1, 1), dtype=np.int64)),
                       (z1, np.zeros(1), 1.0), legs, 0, 0, ro1, ro1, ro1, ro1,
                       np.zeros((8, 2), dtype=np.int64), ro1, ro1, 1, 1e6,
                       discounts=ro(np.ones(1)))
    conflict_lists(ro(np.zeros(81, dtype=bool)), 0, 0, ro1, np.zeros((8, 2), dtype=np.int64),
                   leg_csr(ro1, ro1, ro1, 1), 1)
    table = (ro(z1), ro(z1), ro(z1), ro(np.zeros((1, 2, 3), dtype=np.int64)))
    near_rows(table[0], table[2], table[3], 1, (0, 0), 1.0, True)
    peer_context(*table, z1, 1, 0, (2, 2), 0, 0, ro(np.zeros((1, 2), dtype=np.int64)), z2, z2,
                 z2, (0, 0), 1.0, 1, 1.0, True, 1.0)
    # a near-peer decision in one call (the separation's tables or their stand-ins are
    # read-only alike)
    statics = PeerStatics(
        offs=ro(np.zeros((1, 2), dtype=np.int64)), cell_m=1.0, n_h=1, apf_range_m=1.0,
        locality=True, w_comp=1.0, cos_sector=0.5, heading_deg=45.0, decay_per_m=0.1, k=1.0,
        k_coll=2.0, gamma0=0.5, pairs=pair_table(1.0, 1.0, 0.1, 1.0, 2.0, 0.5, units),
        clear_cells=0.0, legs=None, csr=None, lists=None, n_legs=1, penalty=1e6,
        seq=(ro1,) * 9 + (ro(np.zeros((3, 1), dtype=np.int64)),) * 2, units=units,
        dirs=np.zeros((8, 2), dtype=np.int64), discounts=ro(np.ones(1)))
    peer_decision(table, z1.copy(), 1, 0, (2, 2), 0, 0, z2, z2.copy(), z2.copy(), (0, 0), ro1,
                  statics)
    # the planner's pair tables are read-only, and cover the range or not
    for max_half in (0, MAX_PAIR_HALF):
        competition_penalties(0, 0, ro1, ro1, ro1, ro1, 1.0,
                              np.zeros((1, 1, 2), dtype=np.int64),
                              np.zeros((1, 1), dtype=np.int64), np.ones(1), units, 10.0, 0.1,
                              0.5, 45.0, 1.0, 2.0, ro1, ro1, 0.5,
                              pair_table(1.0, 10.0, 0.1, 1.0, 2.0, 0.5, units, max_half))


@numba.njit(cache=True)
def _comp_pairs(pos: NDArray[np.float64], n: NDArray[np.int64], peer_xy: NDArray[np.float64],
                r2: float, near: NDArray[np.bool_], peer_in: NDArray[np.bool_]
                ) -> None:  # pragma: no cover - compiled
    n_peers = peer_xy.shape[0]
    for s in range(pos.shape[0]):
        for p in range(n_peers):
            dx = pos[s, 0] - peer_xy[p, n[s], 0]
            dy = pos[s, 1] - peer_xy[p, n[s], 1]
            if dx**2 + dy**2 < r2:
                near[s] = True
                peer_in[p] = True


@numba.njit(cache=True)
def _pair_buffers(pos: NDArray[np.float64], n: NDArray[np.int64], peer_xy: NDArray[np.float64],
                  r2: float) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64],
                                      NDArray[np.float64], NDArray[np.float64],
                                      NDArray[np.float64]]:  # pragma: no cover - compiled
    """The states within range of a peer (squared distance below ``r2``), the peers within
    range of one of them, and room for their pairs: ``(states, peers, pa, rel, rho, arg)``,
    the last four sized for every (state, peer) pair and to be cut to the pairs kept."""
    near = np.zeros(pos.shape[0], dtype=np.bool_)
    peer_in = np.zeros(peer_xy.shape[0], dtype=np.bool_)
    _comp_pairs(pos, n, peer_xy, r2, near, peer_in)
    states, peers = np.flatnonzero(near), np.flatnonzero(peer_in)
    n_max = states.size * peers.size
    return (states, peers, np.empty(n_max, dtype=np.int64), np.empty((n_max, 2)),
            np.empty(n_max), np.empty(n_max))


@numba.njit(cache=True)
def _live_pairs(pos: NDArray[np.float64], n: NDArray[np.int64], peer_xy: NDArray[np.float64],
                r2: float, neg_decay: float
                ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64],
                           NDArray[np.float64], NDArray[np.float64],
                           NDArray[np.float64]]:  # pragma: no cover - compiled
    """Pass 1 of the competition force on states ``pos`` (S, 2) at depths ``n`` (S,): the
    states within range of a peer (``i`` (B,), squared distance below ``r2``), and for each
    the pairs with the peers within range of one of them (``peer_in``) that are not surely
    out of range (squared distance below ``r2 (1 + 1e-12)``; the others' terms are exactly
    0, as their distance is at least the range), in the peers' order: state ``b``'s pairs
    are ``start[b] .. start[b + 1]`` of ``pa`` (L,) the peer, ``rel`` (L, 2) the offset
    state - peer, ``rho`` (L,) its length and ``arg`` (L,) ``neg_decay * rho``."""
    i, pk, pa, rel, rho, arg = _pair_buffers(pos, n, peer_xy, r2)
    lim = r2 * (1.0 + 1e-12)
    start = np.empty(i.size + 1, dtype=np.int64)
    c = 0
    for b in range(i.size):
        s = i[b]
        start[b] = c
        for a in pk:
            dx = pos[s, 0] - peer_xy[a, n[s], 0]
            dy = pos[s, 1] - peer_xy[a, n[s], 1]
            if dx**2 + dy**2 < lim:
                pa[c] = a
                rel[c, 0], rel[c, 1] = dx, dy
                rho[c] = np.hypot(dx, dy)
                arg[c] = neg_decay * rho[c]
                c += 1
    start[i.size] = c
    return i, start, pa[:c], rel[:c], rho[:c], arg[:c]


@numba.njit(inline="always")
def _same_cell_push(ux: float, uy: float, g: int, hb: int, side: float,
                    units: NDArray[np.float64]) -> tuple[float, float]:  # pragma: no cover
    """Eq. 30's direction when a peer is in the same cell: own heading's unit ``(ux, uy)``
    minus the peer's (heading ``g``), normalised; on equal headings, to the right of own
    heading ``hb`` (``side`` +1) or the left (-1)."""
    ex, ey = ux - units[g, 0], uy - units[g, 1]
    sn = np.hypot(ex, ey)
    if sn > 1e-9:
        return ex / sn, ey / sn
    rgt = (hb + 2) % 8
    return units[rgt, 0] * side, units[rgt, 1] * side


@numba.njit(cache=True)
def _pair_forces(i: NDArray[np.int64], start: NDArray[np.int64], pa: NDArray[np.int64],
                 rel: NDArray[np.float64], rho: NDArray[np.float64], e: NDArray[np.float64],
                 n: NDArray[np.int64], h: NDArray[np.int64], peer_h: NDArray[np.int64],
                 side: NDArray[np.float64], units: NDArray[np.float64], range_m: float,
                 cos_sector: float, heading_deg: float, k: float, k_coll: float
                 ) -> NDArray[np.float64]:  # pragma: no cover - compiled
    """Pass 2: eqs. 30-31's force (B, 2) on each near state ``i[b]`` (heading ``h[i[b]]``,
    depth ``n[i[b]]``), summed over its pairs of :func:`_live_pairs` in the peers' order,
    ``e`` (L,) the pairs' ``exp(-decay rho)``."""
    out = np.zeros((i.size, 2))
    for b in range(i.size):
        hb, nb = h[i[b]], n[i[b]]
        hh = hb % 8
        ux, uy = units[hh, 0], units[hh, 1]
        fx = 0.0
        fy = 0.0
        for j in range(start[b], start[b + 1]):
            a = pa[j]
            r = rho[j]
            hj = peer_h[a, nb]
            g = hj % 8
            dh = abs((hb - hj + 4) % 8 - 4) * 45.0
            if r > 0.0:
                cs = ((-rel[j, 0]) * ux + (-rel[j, 1]) * uy) / r
                active = r < range_m and cs >= cos_sector and dh <= heading_deg
                vx = rel[j, 0] / r
                vy = rel[j, 1] / r
                mag = k * e[j] if active else 0.0
            else:
                active = r < range_m and dh <= heading_deg
                vx, vy = _same_cell_push(ux, uy, g, hb, side[a], units)
                mag = k_coll * e[j] if active else 0.0
            px, py = mag * vx, mag * vy
            if j == start[b]:
                fx, fy = px, py
            else:
                fx += px
                fy += py
        out[b, 0] = fx
        out[b, 1] = fy
    return out


def competition_forces(pos: NDArray[np.float64], n: NDArray[np.int64], h: NDArray[np.int64],
                       peer_xy: NDArray[np.float64], peer_h: NDArray[np.int64],
                       side: NDArray[np.float64], units: NDArray[np.float64], range_m: float,
                       decay_per_m: float, cos_sector: float, heading_deg: float, k: float,
                       k_coll: float) -> tuple[NDArray[np.bool_], NDArray[np.int64],
                                               NDArray[np.float64]]:
    """The planner's competition forces (eqs. 30-31) on states ``pos`` (S, 2) metres at
    depths ``n`` and headings ``h`` (S,) from the peers' planned positions ``peer_xy``
    (P, N, 2) and headings ``peer_h`` (P, N), with ``side`` (P,) the same-cell tie-break:
    ``(near`` (S,) the states within ``range_m`` of some peer, ``i`` their indices, ``force``
    (len(i), 2)), the very values of :func:`autonomy.core.costs.competition_force` over the
    peers within range of any near state, summed in the peers' order (leaving out only the
    pairs surely beyond ``range_m``, whose terms are 0). ``cos_sector`` and ``heading_deg``
    are its thresholds (:func:`autonomy.core.costs.competition_limits`). The exponentials
    are numpy's (numba's ``exp`` may differ by an ulp): one ``np.exp`` between two compiled
    passes."""
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    n = np.ascontiguousarray(n, dtype=np.int64)
    peer_xy = np.ascontiguousarray(peer_xy, dtype=np.float64)
    i, start, pa, rel, rho, arg = _live_pairs(pos, n, peer_xy, range_m**2, -decay_per_m)
    near = np.zeros(pos.shape[0], dtype=np.bool_)
    near[i] = True
    e = np.exp(arg)
    out = _pair_forces(i, start, pa, rel, rho, e, n, np.ascontiguousarray(h, dtype=np.int64),
                       np.ascontiguousarray(peer_h, dtype=np.int64),
                       np.ascontiguousarray(side, dtype=np.float64), units, range_m,
                       cos_sector, heading_deg, k, k_coll)
    return near, i, out


@numba.njit(inline="always")
def _pair_of(ox: int, oy: int, cell_m: float, r2: float, lim: float, range_m: float,
             neg_decay: float, k: float, k_coll: float, cos_sector: float,
             units: NDArray[np.float64], out: NDArray[np.float64],
             sector: NDArray[np.bool_]) -> None:  # pragma: no cover - compiled
    """One peer pair's terms at cell offset ``(ox, oy)`` (state - peer) into ``out`` (6,):
    inside (``d2 < r2``), candidate (``d2 < lim``), ``k exp(-decay rho)`` (``k_coll`` in the
    same cell), the unit offset ``(dx, dy) / rho``, and ``sector`` (8,): by own heading,
    eqs. 30-31's range and sector conditions (the same cell: in range). The offset in metres
    is ``ox cell_m``, which is the difference of the two positions' products whenever they
    are exact (an integer ``cell_m``, as every bundled scenario's)."""
    dx = float(ox) * cell_m
    dy = float(oy) * cell_m
    d2 = dx**2 + dy**2
    out[0] = 1.0 if d2 < r2 else 0.0
    out[1] = 1.0 if d2 < lim else 0.0
    r = np.hypot(dx, dy)
    if r > 0.0:
        out[2] = k * np.exp(neg_decay * r)
        out[3], out[4] = dx / r, dy / r
        for h in range(8):
            sector[h] = r < range_m and ((-dx) * units[h, 0] + (-dy) * units[h, 1]) / r \
                >= cos_sector
    else:
        out[2] = k_coll * np.exp(neg_decay * r)
        out[3], out[4] = 0.0, 0.0
        for h in range(8):
            sector[h] = r < range_m


@numba.njit(cache=True)
def _pair_table(half: int, cell_m: float, range_m: float, neg_decay: float, k: float,
                k_coll: float, cos_sector: float, units: NDArray[np.float64]
                ) -> tuple[NDArray[np.bool_], NDArray[np.bool_],
                           NDArray[np.float64]]:  # pragma: no cover - compiled
    side = 2 * half + 1
    r2 = range_m**2
    lim = r2 * (1.0 + 1e-12)
    inside = np.zeros(side * side, dtype=np.bool_)
    act = np.zeros((side * side, 8), dtype=np.bool_)
    mv = np.zeros((side * side, 3))
    out = np.zeros(6)
    sector = np.zeros(8, dtype=np.bool_)
    for a in range(side):
        for b in range(side):
            _pair_of(a - half, b - half, cell_m, r2, lim, range_m, neg_decay, k, k_coll,
                     cos_sector, units, out, sector)
            j = a * side + b
            inside[j] = out[0] != 0.0
            for h in range(8):
                act[j, h] = out[1] != 0.0 and sector[h]
            mv[j, 0], mv[j, 1], mv[j, 2] = out[2], out[3], out[4]
    return inside, act, mv


# the widest pair table (offsets -MAX_PAIR_HALF .. MAX_PAIR_HALF cells); pairs farther off
# than it, on grids of cells much smaller than the competition's range, are computed as met
MAX_PAIR_HALF = 48

PairTable = tuple[int, bool, NDArray[np.bool_], NDArray[np.bool_], NDArray[np.float64]]


def pair_table(cell_m: float, range_m: float, decay_per_m: float, k: float, k_coll: float,
               cos_sector: float, units: NDArray[np.float64],
               max_half: int = MAX_PAIR_HALF) -> PairTable:
    """The competition's peer-pair terms by integer cell offset ``(ox, oy)`` (state - peer),
    for :func:`competition_penalties`: ``(half, covers, inside, act, mv)`` over the offsets
    ``-half .. half`` in each axis, flat index ``j = (ox + half) (2 half + 1) + oy + half``,
    as :func:`_pair_of` gives them: ``inside`` (J,) within ``range_m``, ``act`` (J, 8) by own
    heading a candidate that passes eqs. 30-31's range and sector conditions, ``mv`` (J, 3)
    the pair's ``k exp(-decay rho)`` (``k_coll`` in the same cell) and unit offset
    (``units`` (8, 2) the headings' unit vectors); ``covers``: every pair within range lies
    in the table (``half`` reaches ``ceil(range_m / cell_m) + 1`` within ``max_half``).
    Read-only; a caller builds it once per set of parameters."""
    if not (cell_m > 0 and range_m >= 0 and max_half >= 0):
        raise ValueError(f"pair_table: needs cell_m > 0, range_m >= 0, max_half >= 0; got "
                         f"{cell_m}, {range_m}, {max_half}")
    need = int(np.ceil(range_m / cell_m)) + 1
    half = min(need, int(max_half))
    inside, act, mv = _pair_table(half, float(cell_m), float(range_m), -float(decay_per_m),
                                  float(k), float(k_coll), float(cos_sector),
                                  np.ascontiguousarray(units, dtype=np.float64))
    for a in (inside, act, mv):
        a.setflags(write=False)
    return half, half >= need, inside, act, mv


@numba.njit(cache=True)
def _state_force(cx: int, cy: int, hb: int, nb: int, peer_cells: NDArray[np.int64],
                 peer_h: NDArray[np.int64], side: NDArray[np.float64],
                 units: NDArray[np.float64], gate: NDArray[np.bool_], cell_m: float,
                 range_m: float, neg_decay: float, k: float, k_coll: float, cos_sector: float,
                 half: int, inside_t: NDArray[np.bool_], act_t: NDArray[np.bool_],
                 mv_t: NDArray[np.float64]
                 ) -> tuple[bool, bool, float, float]:  # pragma: no cover - compiled
    """One state's competition force in full (cell ``(cx, cy)``, heading ``hb``, depth
    ``nb``): its pairs in the peers' order, each from the table or, beyond it, computed
    (:func:`_pair_of`), a same-cell pair pushed by eq. 30's rule (:func:`_same_cell_push`).
    ``(near, active, fx, fy)``: a peer within range, an active pair, the force."""
    r2 = range_m**2
    lim = r2 * (1.0 + 1e-12)
    out = np.zeros(6)
    sector = np.zeros(8, dtype=np.bool_)
    w = 2 * half + 1
    hh = hb % 8
    fx = 0.0
    fy = 0.0
    near = False
    active = False
    for p in range(peer_cells.shape[0]):
        ox, oy = cx - peer_cells[p, nb, 0], cy - peer_cells[p, nb, 1]
        if abs(ox) <= half and abs(oy) <= half:
            j = (ox + half) * w + oy + half
            inside, ok = inside_t[j], act_t[j, hh]
            mag, vx, vy = mv_t[j, 0], mv_t[j, 1], mv_t[j, 2]
        else:
            _pair_of(ox, oy, cell_m, r2, lim, range_m, neg_decay, k, k_coll, cos_sector,
                     units, out, sector)
            inside, ok = out[0] != 0.0, out[1] != 0.0 and sector[hh]
            mag, vx, vy = out[2], out[3], out[4]
        near |= inside
        if not (ok and gate[p, nb, hh]):
            continue
        if ox == 0 and oy == 0:
            vx, vy = _same_cell_push(units[hh, 0], units[hh, 1], peer_h[p, nb] % 8, hb,
                                     side[p], units)
        active = True
        fx += mag * vx
        fy += mag * vy
    return near, active, fx, fy


@numba.njit(cache=True)
def _competition_penalties(ix: int, iy: int, s_dx: NDArray[np.int64], s_dy: NDArray[np.int64],
                           s_n: NDArray[np.int64], s_h: NDArray[np.int64], cell_m: float,
                           peer_cells: NDArray[np.int64], peer_h: NDArray[np.int64],
                           side: NDArray[np.float64], units: NDArray[np.float64],
                           range_m: float, cos_sector: float, heading_deg: float,
                           neg_decay: float, k: float, k_coll: float,
                           u_to_s: NDArray[np.int64], u_h2: NDArray[np.int64], gamma0: float,
                           half: int, covers: bool, inside_t: NDArray[np.bool_],
                           act_t: NDArray[np.bool_], mv_t: NDArray[np.float64]
                           ) -> tuple[NDArray[np.int64],
                                      NDArray[np.float64]]:  # pragma: no cover - compiled
    """:func:`competition_penalties`: which peers lie within range of some state, then per
    state its pairs with those peers that pass eqs. 30-31's conditions, summed in the peers'
    order into the force, kept where the state lies within range of a peer; then eq. 32 per
    combo whose state feels a force. A pair's terms are read from the table by its cell
    offset; a state with a pair beyond the table or an active one in its own cell is done in
    full by :func:`_state_force`. An inactive pair adds a signed zero (0.0 times its unit
    offset), which changes no force but the sign of a zero one, and so neither ``|F|`` nor
    eq. 32's cos of a force that is not zero; the tests' outcomes do not repeat, so they
    select rather than branch. A state with no active pair has a zero force, so a zero
    penalty: those are left out."""
    n_s, n_p, n_d = s_n.shape[0], peer_cells.shape[0], peer_cells.shape[1]
    w = 2 * half + 1
    center = half * w + half
    # the peers within range of some state (their pairs alone make the forces)
    r2 = range_m**2
    lim = r2 * (1.0 + 1e-12)
    out = np.zeros(6)
    sector = np.zeros(8, dtype=np.bool_)
    peer_in = np.zeros(n_p, dtype=np.bool_)
    for p in range(n_p):
        for s in range(n_s):
            ox = ix + s_dx[s] - peer_cells[p, s_n[s], 0]
            oy = iy + s_dy[s] - peer_cells[p, s_n[s], 1]
            if abs(ox) <= half and abs(oy) <= half:
                inside = inside_t[(ox + half) * w + oy + half]
            elif covers:
                continue
            else:
                _pair_of(ox, oy, cell_m, r2, lim, range_m, neg_decay, k, k_coll, cos_sector,
                         units, out, sector)
                inside = out[0] != 0.0
            if inside:
                peer_in[p] = True
                break
    # gate[p, n, h]: peer p's pairs at depth n can act on a state of heading h (mod 8): the
    # peer is within range of some state and the headings are close (condition 2)
    gate = np.zeros((n_p, n_d, 8), dtype=np.bool_)
    for p in range(n_p):
        if peer_in[p]:
            for n in range(n_d):
                g = peer_h[p, n] % 8
                for h in range(8):
                    gate[p, n, h] = abs((h - g + 4) % 8 - 4) * 45.0 <= heading_deg
    mag_s = np.zeros(n_s)
    fu = np.zeros((n_s, 2))  # the force's direction (where |F| > 0)
    e_s = np.zeros(n_s)  # exp(gamma0 |F|)
    feels = np.zeros(n_s, dtype=np.bool_)
    for s in range(n_s):
        cx, cy = ix + s_dx[s], iy + s_dy[s]
        hb, nb = s_h[s], s_n[s]
        hh = hb % 8
        fx = 0.0
        fy = 0.0
        near = False
        active = False
        full = False
        for p in range(n_p):
            ox, oy = cx - peer_cells[p, nb, 0], cy - peer_cells[p, nb, 1]
            if abs(ox) <= half and abs(oy) <= half:
                j = (ox + half) * w + oy + half
                near |= inside_t[j]
                ok = act_t[j, hh] & gate[p, nb, hh]
                mag = mv_t[j, 0] if ok else 0.0
                fx += mag * mv_t[j, 1]
                fy += mag * mv_t[j, 2]
                active |= ok
                full |= ok & (j == center)
            else:
                full |= not covers
        if full:
            near, active, fx, fy = _state_force(cx, cy, hb, nb, peer_cells, peer_h, side, units,
                                                gate, cell_m, range_m, neg_decay, k, k_coll,
                                                cos_sector, half, inside_t, act_t, mv_t)
        if near and active:
            feels[s] = True
            m = np.hypot(fx, fy)
            mag_s[s] = m
            fu[s, 0], fu[s, 1] = fx, fy
            e_s[s] = np.exp(gamma0 * m)
    # eq. 32 per combo whose state feels a force
    n_u = 0
    for u in range(u_to_s.shape[0]):
        if feels[u_to_s[u]]:
            n_u += 1
    iu = np.empty(n_u, dtype=np.int64)
    pen = np.empty(n_u)
    c = 0
    for u in range(u_to_s.shape[0]):
        s = u_to_s[u]
        if not feels[s]:
            continue
        m = mag_s[s]
        g = u_h2[u] % 8
        if m > 0.0:
            cos_b = (fu[s, 0] * units[g, 0] + fu[s, 1] * units[g, 1]) / m
            x = (1.0 + cos_b) * 0.5
            x = min(max(x, 0.0), 1.0)
            root = np.sqrt(x)
        else:
            root = 0.0
        iu[c] = u
        pen[c] = np.exp(gamma0 * m * root) - e_s[s]
        c += 1
    return iu, pen


def competition_penalties(ix: int, iy: int, s_dx: NDArray[np.int64], s_dy: NDArray[np.int64],
                          s_n: NDArray[np.int64], s_h: NDArray[np.int64], cell_m: float,
                          peer_cells: NDArray[np.int64], peer_h: NDArray[np.int64],
                          side: NDArray[np.float64], units: NDArray[np.float64],
                          range_m: float, decay_per_m: float, cos_sector: float,
                          heading_deg: float, k: float, k_coll: float,
                          u_to_s: NDArray[np.int64], u_h2: NDArray[np.int64],
                          gamma0: float,
                          pairs: PairTable | None = None
                          ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Eq. 32's competition penalty (:func:`autonomy.core.costs.competition_penalty`) of the
    planner's unique combos, from a start cell ``(ix, iy)``: states at cell offsets
    ``(s_dx, s_dy)``, depths ``s_n``, headings ``s_h`` (S,); combo ``u`` moves from state
    ``u_to_s[u]`` to heading ``u_h2[u]`` (U,); the peers' planned cells ``peer_cells`` (P, N,
    2) int and headings ``peer_h`` (P, N), ``side`` (P,) their same-cell tie-break. Returns
    ``(iu, penalty)``: the combos whose state feels a force (a peer within ``range_m`` that
    passes eqs. 30-31's conditions) and their ``J_c2 - exp(gamma0 |F|)`` (the other combos'
    are 0). A pair's terms depend on its cell offset alone, and are read from ``pairs``
    (:func:`pair_table` of these parameters, built here if not given). The same values, to
    the bit, as :func:`competition_forces` on the positions ``cells * cell_m`` followed by
    ``competition_penalty`` (which also gives the zeros) wherever those products are exact
    (an integer ``cell_m``); otherwise the offsets' own products. Its exponentials are
    numba's (libm's); they gave numpy's bits on every value tried here, and the test against
    the numpy form checks it."""
    if pairs is None:
        pairs = pair_table(cell_m, range_m, decay_per_m, k, k_coll, cos_sector, units)
    half, covers, inside, act, mv = pairs
    return _competition_penalties(
        int(ix), int(iy), s_dx, s_dy, s_n, s_h, float(cell_m),
        np.ascontiguousarray(peer_cells, dtype=np.int64),
        np.ascontiguousarray(peer_h, dtype=np.int64),
        np.ascontiguousarray(side, dtype=np.float64), units, range_m, cos_sector,
        heading_deg, -decay_per_m, k, k_coll, u_to_s, u_h2, gamma0, int(half), bool(covers),
        inside, act, mv)


@numba.njit(cache=True)
def _peer_decision(ids: NDArray[np.int64], steps: NDArray[np.int64], lens: NDArray[np.int64],
                   tracks: NDArray[np.int64], rows: NDArray[np.int64], uav: int, k: int,
                   nx: int, ny: int, x0: int, y0: int, info: NDArray[np.float64],
                   coop: NDArray[np.float64], coop_rep: NDArray[np.float64], ix: int, iy: int,
                   idx: NDArray[np.int64],
                   # the statics (PeerStatics.packed)
                   offs: NDArray[np.int64], cell_m: float, n_h: int, apf_range_m: float,
                   locality: bool, clear_cells: float, w_comp: float,
                   s_dx: NDArray[np.int64], s_dy: NDArray[np.int64], s_n: NDArray[np.int64],
                   s_h: NDArray[np.int64], units: NDArray[np.float64], cos_sector: float,
                   heading_deg: float, neg_decay: float, k_apf: float, k_coll: float,
                   u_to_s: NDArray[np.int64], u_h2: NDArray[np.int64], gamma0: float,
                   half: int, covers: bool, inside_t: NDArray[np.bool_],
                   act_t: NDArray[np.bool_], mv_t: NDArray[np.float64],
                   leg_table: NDArray[np.bool_], r: int, r_near: int, ptr: NDArray[np.int64],
                   order: NDArray[np.int64], reach: NDArray[np.int64], big: int,
                   l_h2: NDArray[np.int64], dirs: NDArray[np.int64], u_n: NDArray[np.int64],
                   u_to_l: NDArray[np.int64], n_legs: int, penalty: float,
                   lptr: NDArray[np.int64], lorder: NDArray[np.int64], ext: int,
                   comp_idx: NDArray[np.int64], win_fc: NDArray[np.int64],
                   d: NDArray[np.float64]) -> tuple[int, float]:  # pragma: no cover - compiled
    info_p, coop_new, _center, peer_cells, peer_h, side, q = _peer_context(
        ids, steps, lens, tracks, rows, uav, k, nx, ny, x0, y0, offs, info, coop, coop_rep,
        ix, iy, cell_m, n_h, apf_range_m, locality, clear_cells)
    # the planner's one-cell step values: coop_rep, or info + coop_new (its gain2)
    w = info.shape[0]
    gain = np.empty(2 * w * w)
    for a in range(w):
        for b in range(w):
            gain[a * w + b] = coop_rep[a, b]
            gain[w * w + a * w + b] = info_p[a, b] + coop_new[a, b]
    with_comp = peer_cells.shape[0] > 0 and w_comp != 0.0
    if with_comp:
        iu, pen = _competition_penalties(ix, iy, s_dx, s_dy, s_n, s_h, cell_m, peer_cells,
                                         peer_h, side, units, apf_range_m, cos_sector,
                                         heading_deg, neg_decay, k_apf, k_coll, u_to_s, u_h2,
                                         gamma0, half, covers, inside_t, act_t, mv_t)
    else:
        iu, pen = np.zeros(0, dtype=np.int64), np.zeros(0)
    v = np.empty((idx.shape[0], n_h))
    # fill, want_best, tree: true, as runtime values (a literal True would compile another
    # form of the callee than the planner's call-by-call path uses)
    on = idx.shape[0] > 0
    return _add_peer_terms(v, idx, comp_idx, with_comp, iu, pen, w_comp, q, leg_table, r,
                           r_near, ix, iy, ptr, order, reach, big, l_h2, dirs, u_n, u_to_l,
                           n_legs, penalty, on, gain, win_fc, on, d, lptr, lorder, ext, on)


class PeerStatics:
    """What a decision with near peers reads besides the peers' plans and the window, fixed
    per configuration, cell size, horizon and start heading, for :func:`peer_decision`,
    checked and packed once:

    * ``offs`` (F, 2) the footprint's cell offsets (F = 1, the centre), ``cell_m``, the
      horizon ``n_h``, ``apf_range_m`` and ``locality`` as :func:`peer_context` takes them;
    * the competition's weight ``w_comp`` (``lambda_3 (1 - alpha)``; 0: no competition
      term) and its parameters as :func:`competition_penalties` takes them (``cos_sector``,
      ``heading_deg``, ``decay_per_m``, ``k``, ``k_coll``, ``gamma0``), with its
      :func:`pair_table` ``pairs``;
    * the separation's clearance ``clear_cells`` and, where it is positive (else None), its
      conflict table ``legs = (table, r, r_near)``
      (:meth:`autonomy.core.separation.PeerLegs.table`), :func:`leg_csr` ``csr`` and
      :func:`conflict_lists` ``lists``; ``n_legs`` and ``penalty`` as :func:`add_peer_terms`
      takes them;
    * ``seq = (s_dx, s_dy, s_n, s_h, u_to_s, u_h2, l_h2, u_n, u_to_l, comp_idx, win_fc)``:
      the sequence table's states, combos, legs, steps and one-cell ids (the planner's
      ``_Tables``); ``units`` (8, 2) and ``dirs`` (8, 2) the headings' unit vectors and
      moves; ``discounts`` (N,) eq. 38's weights."""

    __slots__ = ("packed",)

    def __init__(self, *, offs: NDArray[np.int64], cell_m: float, n_h: int,
                 apf_range_m: float, locality: bool, w_comp: float, cos_sector: float,
                 heading_deg: float, decay_per_m: float, k: float, k_coll: float,
                 gamma0: float, pairs: PairTable, clear_cells: float,
                 legs: tuple[NDArray[np.bool_], int, int] | None,
                 csr: tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], int]
                 | None,
                 lists: tuple[NDArray[np.int64], NDArray[np.int64], int] | None,
                 n_legs: int, penalty: float, seq: tuple[NDArray[np.int64], ...],
                 units: NDArray[np.float64], dirs: NDArray[np.int64],
                 discounts: NDArray[np.float64]) -> None:
        i64, f64 = np.int64, np.float64

        # the planner's tables are read-only, its unit vectors and moves not: so the compiled
        # bodies this call chains are the forms its call-by-call path compiles
        def fixed(a: NDArray, dtype: type) -> NDArray:  # C order, read-only
            out: NDArray = np.ascontiguousarray(a, dtype=dtype).view()
            out.setflags(write=False)
            return out

        def plain(a: NDArray, dtype: type) -> NDArray:  # as given, in C order
            return np.ascontiguousarray(a, dtype=dtype)

        s_dx, s_dy, s_n, s_h, u_to_s, u_h2, l_h2, u_n, u_to_l, comp_idx, win_fc = (
            fixed(a, i64) for a in seq)
        if offs.shape != (1, 2) or win_fc.shape != comp_idx.shape \
                or comp_idx.shape != (3**n_h, n_h) or discounts.shape != (n_h,):
            raise ValueError(f"PeerStatics: needs a one-cell footprint (offs {offs.shape}) "
                             f"and prefix tables of all 3^N sequences of N = {n_h} steps "
                             f"with N discounts; got {comp_idx.shape}, {win_fc.shape}, "
                             f"{discounts.shape}")
        half, covers, inside, act, mv = pairs
        if legs is None or csr is None or lists is None or not clear_cells > 0:
            leg_table, r, r_near = _NO_TABLE, 0, 0
            ptr, order, reach, big = _NO_CSR
            lptr, lorder, ext = _NO_LISTS
            clear_cells = 0.0
        else:
            leg_table, r, r_near = legs
            ptr, order, reach, big = csr
            lptr, lorder, ext = lists
        self.packed = (
            fixed(offs, i64), float(cell_m), int(n_h), float(apf_range_m), bool(locality),
            float(clear_cells), float(w_comp), s_dx, s_dy, s_n, s_h, plain(units, f64),
            float(cos_sector), float(heading_deg), -float(decay_per_m), float(k),
            float(k_coll), u_to_s, u_h2, float(gamma0), int(half), bool(covers),
            fixed(inside, np.bool_), fixed(act, np.bool_), fixed(mv, f64),
            fixed(leg_table, np.bool_), int(r), int(r_near), fixed(ptr, i64),
            fixed(order, i64), fixed(reach, i64), int(big), l_h2, plain(dirs, i64), u_n,
            u_to_l, int(n_legs), float(penalty), fixed(lptr, i64), fixed(lorder, i64),
            int(ext), comp_idx, win_fc, fixed(discounts, f64))


def peer_decision(table: tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64],
                               NDArray[np.int64]],
                  rows: NDArray[np.int64], uav: int, k: int, shape: tuple[int, int], x0: int,
                  y0: int, info: NDArray[np.float64], coop: NDArray[np.float64],
                  coop_rep: NDArray[np.float64], at: tuple[int, int], idx: NDArray[np.int64],
                  statics: PeerStatics) -> tuple[int, float]:
    """A one-cell-footprint decision with near peers in one compiled call, for the
    planner's exhaustive search without a terminal value: :func:`peer_context` from the peer
    table ``table = (ids, steps, lens, tracks)``'s ``rows`` (int64, C order, as the
    planner's ``PeerTable`` keeps them; the other arguments as there, ``info``, ``coop``,
    ``coop_rep`` (w, w) float64), the step values ``coop_rep`` or ``info + coop_new`` of
    its gain maps, the competition's penalties on the states (:func:`competition_penalties`,
    if any peer feels it and the weight is not 0) and the separation's conflicts, added to
    the sequences' steps read from those values and the best sequence of ``idx`` (int64)
    chosen (:func:`add_peer_terms` with ``fill`` and ``discounts``), the rest from
    ``statics``. ``(b, value)``: the row of ``idx`` and its discounted sum, those of the
    three calls in turn (the same bits; the test runs both)."""
    if idx.shape[0] == 0:
        raise ValueError("peer_decision: no sequence to choose from")
    ids, steps, lens, tracks = table
    b, best = _peer_decision(ids, steps, lens, tracks, rows, uav, k, shape[0], shape[1], x0,
                             y0, info, coop, coop_rep, at[0], at[1], idx, *statics.packed)
    return int(b), float(best)


@numba.njit(cache=True)
def _claimed(st: NDArray[np.int64], after: NDArray[np.int64], lens: NDArray[np.int64],
             nx: int, ny: int, x0: int, y0: int, offs: NDArray[np.int64],
             seen: NDArray[np.bool_], center: NDArray[np.bool_]
             ) -> None:  # pragma: no cover - compiled
    w = seen.shape[0]
    for p in range(st.shape[0]):
        for m in range(2, st.shape[1]):
            if after[p, m] > lens[p]:
                continue
            fx, fy = st[p, m, 0], st[p, m, 1]
            if not (0 <= fx < nx and 0 <= fy < ny):
                continue
            cx, cy = fx - x0, fy - y0
            if 0 <= cx < w and 0 <= cy < w:
                center[cx, cy] = True
            for f in range(offs.shape[0]):
                sx, sy = cx + offs[f, 0], cy + offs[f, 1]
                if 0 <= sx < w and 0 <= sy < w:
                    seen[sx, sy] = True


def claimed_cells(st: NDArray[np.int64], after: NDArray[np.int64], lens: NDArray[np.int64],
                  shape: tuple[int, int], x0: int, y0: int, w: int,
                  offs: NDArray[np.int64]) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """The window cells (w, w) the peers' plans claim: ``(seen, center)``, the cells their
    footprints (``offs`` (F, 2)) cover and the cells they fly over, at the planned states
    ``st[p, 2:]`` (P, N + 2, 3; states at steps k-1 .. k+N) that the plans still hold
    (``after[p, m] <= lens[p]``) and that lie in the grid ``shape``; window cell (0, 0) is
    grid cell ``(x0, y0)``. Boolean marks, so exactly the planner's numpy form."""
    seen = np.zeros((w, w), dtype=np.bool_)
    center = np.zeros((w, w), dtype=np.bool_)
    _claimed(np.ascontiguousarray(st, dtype=np.int64),
             np.ascontiguousarray(after, dtype=np.int64),
             np.ascontiguousarray(lens, dtype=np.int64), int(shape[0]), int(shape[1]),
             int(x0), int(y0), np.ascontiguousarray(offs, dtype=np.int64), seen, center)
    return seen, center
