"""Separation between planned legs: the peers' legs near a UAV, and which own legs conflict.

An extension of the paper's DMPC (it has no collision avoidance). A plan's leg ``n`` flies
from the cell at step ``k + n`` to the cell at step ``k + n + 1`` (``k`` the decision
step). :class:`PeerLegs` holds the peers' planned cells at steps ``k - 1 .. k + N`` and
counts, for own legs, the peer legs of the step before, the same step and the step after
that pass closer than the clearance (in cells). Legs are compared as segments (sets of
points), not at equal times: the UAVs' decisions are not in phase (each decides when it
reaches its cell), so a peer may be up to a step ahead of or behind its plan's clock.
Numpy, and a compiled loop for the counts; the planner subtracts
:data:`SEPARATION_PENALTY` per conflict, and :func:`near_peers` tells the agent which peers
its next legs pass near (to fly those legs at a vertical offset).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from autonomy.core.kernels import leg_conflicts, legs_near

#: cost of one planned leg too close to a peer's (far above any sum of index terms)
SEPARATION_PENALTY = 1e6


@dataclass(frozen=True)
class PeerLegs:
    """``q`` (P, N + 2, 2) int: peer cells at steps k-1 .. k+N; ``clear_cells`` the clearance."""

    q: NDArray[np.int64]
    clear_cells: float

    @classmethod
    def of(cls, peer_states: Iterable[Iterable[Any]], at: tuple[int, int], n_h: int,
           clear_cells: float) -> PeerLegs | None:
        """From each peer's planned states (objects with ``ix``/``iy``) at steps
        k-1 .. k+N; only peers that can come within reach of cell ``at`` in the horizon.
        None when there is nothing to keep clear of."""
        if clear_cells <= 0:
            return None
        q = [[(int(p.ix), int(p.iy)) for p in states] for states in peer_states]
        if not q:
            return None
        return cls.of_cells(np.array(q, dtype=np.int64).reshape(len(q), -1, 2), at, n_h,
                            clear_cells)

    @classmethod
    def of_cells(cls, cells: NDArray[np.int64], at: tuple[int, int], n_h: int,
                 clear_cells: float) -> PeerLegs | None:
        """:meth:`of` from the peers' planned cells ``cells`` (P, N + 2, 2) at steps
        k-1 .. k+N."""
        if clear_cells <= 0 or cells.shape[0] == 0:
            return None
        c = np.asarray(cells, dtype=np.int64)
        keep = legs_near(c, at, clear_cells)  # the peers whose legs can come that close
        if not keep.any():
            return None
        return cls(np.ascontiguousarray(c[keep]), clear_cells)

    def conflicts(self, n: NDArray | int, x0: NDArray, y0: NDArray, x1: NDArray,
                  y1: NDArray) -> NDArray[np.int64]:
        """Conflicts of own legs (x0, y0) -> (x1, y1) at depth ``n`` (integer cells, one
        move apart; arrays of one shape, ``n`` broadcast to it) with the peers' legs of
        depths n-1, n and n+1: a look-up of :func:`_conflict_table` by the two legs'
        moves and their relative start (compiled: :func:`autonomy.core.kernels.leg_conflicts`)."""
        table, r, _ = self.table()
        shape = np.shape(x0)
        nn = np.ravel(np.broadcast_to(np.asarray(n), shape))
        out = leg_conflicts(self.q, table, r, nn, np.ravel(x0), np.ravel(y0), np.ravel(x1),
                            np.ravel(y1))
        return out.reshape(shape)

    def table(self) -> tuple[NDArray[np.bool_], int, int]:
        """The conflict table of this clearance and its half-width ``r``
        (:func:`_conflict_table`), and the half-width ``floor(clear_cells + 2)`` past which
        no two legs conflict (each leg moves at most one cell in an axis, so legs whose starts
        are ``d`` cells apart in an axis stay at least ``d - 2`` apart in it), for the
        planner's compiled pass (:func:`autonomy.core.kernels.add_peer_terms`)."""
        return _tables(self.clear_cells)

    @staticmethod
    def tables_of(clear_cells: float) -> tuple[NDArray[np.bool_], int, int]:
        """:meth:`table` of a clearance, without the legs (built once per clearance)."""
        return _tables(clear_cells)


@lru_cache(maxsize=8)
def _tables(clear_cells: float) -> tuple[NDArray[np.bool_], int, int]:
    """:meth:`PeerLegs.table` of a clearance, built once."""
    table, r = _conflict_table(round(clear_cells, 9))
    return table, r, min(r, int(math.floor(clear_cells + 2.0)))


@lru_cache(maxsize=8)
def _conflict_table(clear_cells: float) -> tuple[NDArray[np.bool_], int]:
    """``table`` (flat, C order) ``[dax+1, day+1, dbx+1, dby+1, rx+r, ry+r]``: whether a
    leg moving (dax, day) from a start (rx, ry) cells from the start of a leg moving
    (dbx, dby) passes within ``clear_cells`` of it (moves in {-1, 0, 1}^2; farther starts
    never do)."""
    r = int(math.ceil(clear_cells + 2.0 * math.sqrt(2.0)))
    mv = np.arange(-1, 2)
    off = np.arange(-r, r + 1)
    dax, day, dbx, dby, rx, ry = np.meshgrid(mv, mv, mv, mv, off, off, indexing="ij")
    z = np.zeros(dax.shape)
    d = segment_distance_xy(rx.astype(float), ry.astype(float), (rx + dax).astype(float),
                            (ry + day).astype(float), z, z, dbx.astype(float),
                            dby.astype(float))
    table = (d < clear_cells).ravel()
    table.setflags(write=False)
    return table, r


def segment_distance(a0: NDArray, a1: NDArray, b0: NDArray, b1: NDArray) -> NDArray:
    """Distance between 2-D segments a0-a1 and b0-b1 (broadcast; last axis x, y): 0 where
    they cross, else the least of the four endpoint-to-segment distances."""
    a0, a1, b0, b1 = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64)
                                           for a in (a0, a1, b0, b1)))
    return segment_distance_xy(a0[..., 0], a0[..., 1], a1[..., 0], a1[..., 1], b0[..., 0],
                               b0[..., 1], b1[..., 0], b1[..., 1])


def segment_distance_xy(ax0: NDArray, ay0: NDArray, ax1: NDArray, ay1: NDArray,
                        bx0: NDArray, by0: NDArray, bx1: NDArray, by1: NDArray) -> NDArray:
    """:func:`segment_distance` on separate coordinate arrays (no tiny last axis: faster)."""
    dax, day, dbx, dby = ax1 - ax0, ay1 - ay0, bx1 - bx0, by1 - by0
    o1 = dax * (by0 - ay0) - day * (bx0 - ax0)
    o2 = dax * (by1 - ay0) - day * (bx1 - ax0)
    o3 = dbx * (ay0 - by0) - dby * (ax0 - bx0)
    o4 = dbx * (ay1 - by0) - dby * (ax1 - bx0)
    crossing = (o1 * o2 < 0) & (o3 * o4 < 0)
    d = np.minimum(np.minimum(_point_segment(ax0, ay0, bx0, by0, dbx, dby),
                              _point_segment(ax1, ay1, bx0, by0, dbx, dby)),
                   np.minimum(_point_segment(bx0, by0, ax0, ay0, dax, day),
                              _point_segment(bx1, by1, ax0, ay0, dax, day)))
    return np.where(crossing, 0.0, d)


def _point_segment(px: NDArray, py: NDArray, sx: NDArray, sy: NDArray, dx: NDArray,
                   dy: NDArray) -> NDArray:
    """Distance from points to segments starting at (sx, sy) with direction (dx, dy)."""
    ll = dx * dx + dy * dy
    t = np.clip(((px - sx) * dx + (py - sy) * dy) / np.where(ll > 0, ll, 1.0), 0.0, 1.0)
    return np.hypot(px - sx - t * dx, py - sy - t * dy)


def near_peers(uav: int, start: Any, cells: NDArray, peer_states: Mapping[int, Iterable[Any]],
               legs: int, near_cells: float) -> tuple[int, ...]:
    """The peers whose planned legs (steps k-1 .. k+legs, ``peer_states[u]``: their states
    at steps k-1 .. k+legs+1) come within ``near_cells`` of this UAV's next ``legs`` legs
    (from ``start`` through ``cells[:legs]``): the ones to keep a vertical offset from."""
    pts = [(int(start.ix), int(start.iy))] + [(int(c[0]), int(c[1])) for c in cells[:legs]]
    n = len(pts) - 1
    if n < 1:
        return ()
    x = np.array([p[0] for p in pts], dtype=np.int64)
    y = np.array([p[1] for p in pts], dtype=np.int64)
    out = []
    for u, states in sorted(peer_states.items()):
        if u == uav:
            continue
        pl = PeerLegs.of([list(states)], pts[0], n, near_cells)
        if pl is not None and pl.conflicts(np.arange(n), x[:-1], y[:-1], x[1:], y[1:]).any():
            out.append(u)
    return tuple(out)
