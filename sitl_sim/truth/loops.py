"""Compiled inner loops of the ground truth (numba): the targets' straight segments between
mirror walls, the cells they are in, and the sensor's looks over them.

Each loop does the arithmetic of the numpy form it stands in for, in the same order and
with the same operations (``np.mod`` as numpy computes it: ``fmod``, then the divisor added
to a remainder of the other sign; libm's ``sin``, ``cos`` and ``atan2``, which numpy calls
on this project's machine too), so targets, readings and scores are the same to the bit
(``tests/sitl_sim/truth/test_loops.py`` compares them with the numpy forms). No
``fastmath``. A step of a few targets and a few looks is otherwise a few dozen small numpy
calls, each costing more than its arithmetic. The random draws stay with the callers, in
numpy, in the order they always had.

Compiled on first use and cached on disk (``cache=True``); :func:`warm_up` loads them.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

_TWO_PI = 2.0 * math.pi


@numba.njit(inline="always")
def _np_mod(a: float, b: float) -> float:
    """``np.mod(a, b)`` for a float ``b > 0`` (numpy's ``npy_divmod``)."""
    m = np.fmod(a, b)  # exact, so any correct fmod gives these bits
    if m != 0.0:
        if (b < 0.0) != (m < 0.0):
            m += b
    else:
        m = math.copysign(0.0, b)
    return m


@numba.njit(inline="always")
def _mirror(x: float, w: float) -> tuple[float, bool]:
    """``x`` folded into ``[0, w]`` by mirror walls, and whether the velocity ends flipped."""
    period = 2.0 * w
    m = _np_mod(x, period)
    if m > w:
        return period - m, True
    return m, False


@numba.njit(cache=True)
def move_segments(pos_m: NDArray[np.float64], course_rad: NDArray[np.float64],
                  speed_mps: NDArray[np.float64], next_change_s: NDArray[np.float64],
                  left_s: NDArray[np.float64], width_m: float, height_m: float
                  ) -> tuple[int, NDArray[np.int64]]:
    """One straight segment of every target with time ``left_s > 0`` still to move: it
    moves ``seg = min(left_s, next_change_s)`` seconds, folded into ``[0, w] x [0, h]``
    by mirror walls that flip its velocity, and both clocks go down by ``seg``.

    ``pos_m`` (T, 2), ``course_rad``, ``speed_mps``, ``next_change_s``, ``left_s`` (T,),
    updated in place. Returns ``(moved, due)``: how many targets moved, and the ids of
    those whose heading change is due (``next_change_s <= 0``), ascending.
    """
    n = pos_m.shape[0]
    due = np.empty(n, dtype=np.int64)
    n_due = 0
    moved = 0
    for i in range(n):
        if not left_s[i] > 0.0:
            continue
        moved += 1
        seg = min(left_s[i], next_change_s[i])
        vx = speed_mps[i] * math.sin(course_rad[i])
        vy = speed_mps[i] * math.cos(course_rad[i])
        pos_m[i, 0], fx = _mirror(pos_m[i, 0] + vx * seg, width_m)
        pos_m[i, 1], fy = _mirror(pos_m[i, 1] + vy * seg, height_m)
        if fx:
            vx = -vx
        if fy:
            vy = -vy
        if speed_mps[i] > 0.0:
            course_rad[i] = _np_mod(math.atan2(vx, vy), _TWO_PI)
        left_s[i] -= seg
        next_change_s[i] -= seg
        if next_change_s[i] <= 0.0:
            due[n_due] = i
            n_due += 1
    return moved, due[:n_due]


@numba.njit(cache=True)
def grid_cells(pos_m: NDArray[np.float64], cell_m: float, nx: int, ny: int
               ) -> NDArray[np.int64]:
    """The cell ``(ix, iy)`` of each position (T, 2): ``floor(pos / cell_m)``, the far
    edge in the last cell (clipped to the grid)."""
    n = pos_m.shape[0]
    out = np.empty((n, 2), dtype=np.int64)
    for i in range(n):
        out[i, 0] = min(max(math.floor(pos_m[i, 0] / cell_m), 0), nx - 1)
        out[i, 1] = min(max(math.floor(pos_m[i, 1] / cell_m), 0), ny - 1)
    return out


@numba.njit(cache=True)
def footprint_looks(uav_cells: NDArray[np.int64], offsets: NDArray[np.int64], nx: int,
                    ny: int, target_cells: NDArray[np.int64]
                    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
    """The looks of UAVs at ``uav_cells`` (U, 2) over their footprints ``offsets`` (F, 2),
    clipped to the ``nx x ny`` grid, UAV by UAV in the offsets' order:
    ``(owner (K,), cells (K, 2), has_target (K,))``, ``has_target`` whether one of
    ``target_cells`` (T, 2) is in the look's cell."""
    n_u, n_f, n_t = uav_cells.shape[0], offsets.shape[0], target_cells.shape[0]
    owner = np.empty(n_u * n_f, dtype=np.int64)
    cells = np.empty((n_u * n_f, 2), dtype=np.int64)
    has = np.zeros(n_u * n_f, dtype=np.bool_)
    k = 0
    for u in range(n_u):
        for f in range(n_f):
            x = uav_cells[u, 0] + offsets[f, 0]
            y = uav_cells[u, 1] + offsets[f, 1]
            if x < 0 or x >= nx or y < 0 or y >= ny:
                continue
            owner[k] = u
            cells[k, 0] = x
            cells[k, 1] = y
            for t in range(n_t):
                if target_cells[t, 0] == x and target_cells[t, 1] == y:
                    has[k] = True
                    break
            k += 1
    return owner[:k], cells[:k], has[:k]


@numba.njit(cache=True)
def detected_targets(cells: NDArray[np.int64], detected: NDArray[np.bool_],
                     target_cells: NDArray[np.int64]) -> NDArray[np.int64]:
    """The ids of the targets (T, 2) in a cell of a detecting look (K, 2), ascending."""
    n_t = target_cells.shape[0]
    hit = np.zeros(n_t, dtype=np.bool_)
    for k in range(cells.shape[0]):
        if detected[k]:
            for t in range(n_t):
                if target_cells[t, 0] == cells[k, 0] and target_cells[t, 1] == cells[k, 1]:
                    hit[t] = True
    return np.flatnonzero(hit).astype(np.int64)


def warm_up() -> None:
    """Compile (or load from the disk cache) every loop above, on tiny inputs."""
    pos = np.array([[1.0, 1.0]])
    one = np.ones(1)
    move_segments(pos, one.copy(), one.copy(), one.copy(), one.copy(), 2.0, 2.0)
    cells = grid_cells(pos, 1.0, 2, 2)
    owner, seen, has = footprint_looks(cells, np.zeros((1, 2), dtype=np.int64), 2, 2, cells)
    detected_targets(seen, has, cells)
