"""Grid and UAV kinematics of §2.2.

Frames and conventions used everywhere in the project:

* A grid has ``shape = (nx, ny)`` cells; arrays over it are indexed
  ``a[ix, iy]`` with ``ix`` growing **east** and ``iy`` growing **north**.
  Cell ``(0, 0)`` is the south-west corner; the bottom edge is ``iy == 0``.
* Headings are the paper's 8 orientations, clockwise from north:
  0 N, 1 NE, 2 E, 3 SE, 4 S, 5 SW, 6 W, 7 NW.
* A move is ``-1`` (turn left, 45° anticlockwise), ``0`` (straight) or ``+1``
  (turn right); the UAV turns first and then advances one cell along its new
  heading, so ``o(k+1) in {o(k)-1, o(k), o(k)+1} mod 8``.

A UAV must never leave the area. Not every in-area state is safe: a UAV in
an edge cell heading straight out has no legal move. :func:`viable_states`
computes the *viability kernel* (the states from which an infinite in-area
path exists); the planner restricts every plan to it, which is the paper's
terminal constraint ``x_i(k+N|k) in Xi_if`` of eq. (40).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

N_HEADINGS = 8
#: heading -> (dx, dy) in cells, x east, y north. Shape (8, 2).
DIRS: NDArray[np.int64] = np.array(
    [(0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1)], dtype=np.int64
)
#: the three admissible moves: left, straight, right
MOVES: NDArray[np.int64] = np.array([-1, 0, 1], dtype=np.int64)
MOVE_NAMES = {-1: "left", 0: "straight", 1: "right"}


def heading_rad(h: int | NDArray[np.int64]) -> NDArray[np.float64]:
    """Heading index -> course angle in radians, clockwise from north."""
    return np.asarray(h) * (np.pi / 4.0)


def step(
    ix: NDArray[np.int64] | int,
    iy: NDArray[np.int64] | int,
    h: NDArray[np.int64] | int,
    move: NDArray[np.int64] | int,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Apply ``move`` to state ``(ix, iy, h)``; broadcasts over arrays.

    Returns the new ``(ix, iy, h)``. It does not check the area.
    """
    h2 = (np.asarray(h) + np.asarray(move)) % N_HEADINGS
    d = DIRS[h2]
    return np.asarray(ix) + d[..., 0], np.asarray(iy) + d[..., 1], h2


def in_area(ix: NDArray[np.int64], iy: NDArray[np.int64], shape: tuple[int, int]) -> NDArray:
    """True where cell ``(ix, iy)`` lies inside a grid of ``shape``."""
    ix = np.asarray(ix)
    iy = np.asarray(iy)
    return (ix >= 0) & (ix < shape[0]) & (iy >= 0) & (iy < shape[1])


def _successors(shape: tuple[int, int]) -> list[list[tuple]]:
    """For each heading, the three moves' (inside, x2, y2, h2) over the whole grid."""
    nx, ny = shape
    ixs, iys = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    succ = []
    for h in range(N_HEADINGS):
        row = []
        for m in MOVES:
            x2, y2, h2 = step(ixs, iys, h, m)
            inside = in_area(x2, y2, shape)
            row.append((inside, np.clip(x2, 0, nx - 1), np.clip(y2, 0, ny - 1), int(h2)))
        succ.append(row)
    return succ


@lru_cache(maxsize=16)
def _viable(shape: tuple[int, int], mask_bytes: bytes | None) -> NDArray[np.bool_]:
    nx, ny = shape
    if mask_bytes is None:
        cells = np.ones((nx, ny), dtype=bool)
    else:
        cells = np.frombuffer(mask_bytes, dtype=bool).reshape(nx, ny)
    ok = np.repeat(cells[:, :, None], N_HEADINGS, axis=2)
    succ = _successors(shape)
    while True:
        new = np.zeros_like(ok)
        for h in range(N_HEADINGS):
            acc = np.zeros((nx, ny), dtype=bool)
            for inside, x2, y2, h2 in succ[h]:
                acc |= inside & ok[x2, y2, h2]
            new[:, :, h] = ok[:, :, h] & acc
        if np.array_equal(new, ok):
            break
        ok = new
    ok.setflags(write=False)
    return ok


def _mask_key(shape: tuple[int, int], mask: NDArray[np.bool_] | None) -> bytes | None:
    if mask is None:
        return None
    m = np.ascontiguousarray(mask, dtype=bool)
    if m.shape != tuple(shape):
        raise ValueError(f"mask of shape {m.shape} for a {shape} grid")
    return None if m.all() else m.tobytes()


def viable_states(shape: tuple[int, int],
                  mask: NDArray[np.bool_] | None = None) -> NDArray[np.bool_]:
    """Viability kernel, shape ``(nx, ny, 8)``: True where an infinite legal path exists.

    ``mask`` (nx, ny), if given, is the search area within the grid (an operator's polygon):
    the kernel is then of the paths that stay on its cells. Cached per grid shape and mask,
    read-only.
    """
    sh = (int(shape[0]), int(shape[1]))
    return _viable(sh, _mask_key(sh, mask))


@lru_cache(maxsize=8)
def _to_kernel(shape: tuple[int, int], mask_bytes: bytes | None) -> NDArray[np.int64]:
    nx, ny = shape
    inner = _viable(shape, mask_bytes)
    outer = _viable(shape, None)
    far = np.iinfo(np.int64).max // 2
    dist = np.where(inner, 0, far).astype(np.int64)
    succ = _successors(shape)
    while True:
        new = dist.copy()
        for h in range(N_HEADINGS):
            best = np.full((nx, ny), far, dtype=np.int64)
            for inside, x2, y2, h2 in succ[h]:
                nxt = np.where(inside & outer[x2, y2, h2], dist[x2, y2, h2], far)
                best = np.minimum(best, nxt)
            new[:, :, h] = np.minimum(dist[:, :, h], np.where(best < far, best + 1, far))
        if np.array_equal(new, dist):
            break
        dist = new
    dist.setflags(write=False)
    return dist


def steps_to_kernel(shape: tuple[int, int], mask: NDArray[np.bool_] | None) -> NDArray[np.int64]:
    """Moves from each state ``(nx, ny, 8)`` into the kernel of ``mask`` by legal moves that
    never leave the grid (0 inside it; a huge number where it cannot be reached). A UAV
    outside a new search area follows it down (:func:`transit_move`)."""
    sh = (int(shape[0]), int(shape[1]))
    return _to_kernel(sh, _mask_key(sh, mask))


def transit_move(ix: int, iy: int, h: int, shape: tuple[int, int],
                 mask: NDArray[np.bool_] | None) -> int | None:
    """The move that brings a UAV at ``(ix, iy, h)`` closest to the kernel of ``mask``
    (straight first among equals, then left, then right); None if none is legal."""
    dist = steps_to_kernel(shape, mask)
    outer = viable_states(shape)
    best: tuple[int, int] | None = None
    for m in (0, -1, 1):
        x2, y2, h2 = step(ix, iy, h, m)
        if not in_area(x2, y2, shape) or not outer[int(x2), int(y2), int(h2)]:
            continue
        d = int(dist[int(x2), int(y2), int(h2)])
        if best is None or d < best[0]:
            best = (d, m)
    return None if best is None else best[1]


def legal_moves(ix: int, iy: int, h: int, shape: tuple[int, int]) -> list[int]:
    """The moves from ``(ix, iy, h)`` that stay inside the viability kernel."""
    v = viable_states(shape)
    out = []
    for m in MOVES:
        x2, y2, h2 = step(ix, iy, h, m)
        if in_area(x2, y2, shape) and v[int(x2), int(y2), int(h2)]:
            out.append(int(m))
    return out


def nearest_viable(ix: int, iy: int, heading: int, shape: tuple[int, int],
                   mask: NDArray[np.bool_] | None = None) -> tuple[int, int, int]:
    """The viable state (:func:`viable_states`) nearest to ``(ix, iy, heading)``: the
    cell nearest in Chebyshev rings (the cell clipped into the grid first), then the
    heading nearest by turns; ties go to the lower index. Raises ``ValueError`` when no
    state is viable."""
    ok = viable_states(shape, mask)
    nx, ny = int(shape[0]), int(shape[1])
    cx, cy = min(max(int(ix), 0), nx - 1), min(max(int(iy), 0), ny - 1)
    turns = sorted(range(N_HEADINGS), key=lambda h: (min((h - heading) % N_HEADINGS,
                                                          (heading - h) % N_HEADINGS), h))
    for r in range(max(nx, ny)):
        ring = [(x, y) for x in range(cx - r, cx + r + 1) for y in range(cy - r, cy + r + 1)
                if max(abs(x - cx), abs(y - cy)) == r and 0 <= x < nx and 0 <= y < ny]
        for h in turns:
            for x, y in sorted(ring, key=lambda c: (abs(c[0] - cx) + abs(c[1] - cy), c)):
                if ok[x, y, h]:
                    return x, y, h
    raise ValueError("no viable state in the grid")
