"""The reference DMPC planner for the tests: the full-grid form of
:mod:`autonomy.core.planner` (every gain map and every peer's claimed cells over the whole
grid, every peer processed, ids over the whole grid), which the window-and-near-peers form
must reproduce (``test_planner_fast.py``). Same search, same terms, same tie-breaks."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from autonomy.core import grid
from autonomy.core.cim import CIM
from autonomy.core.costs import cell_gain_maps, competition_force, competition_penalty
from autonomy.core.planner import Plan, UavState
from autonomy.core.separation import SEPARATION_PENALTY, PeerLegs
from autonomy.errors import PlanningError
from protocol.search import SearchConfig

#: order in which a node's children are enumerated (ties go to the first)
MOVE_ORDER: tuple[int, int, int] = (0, -1, 1)
_MOVES = np.array(MOVE_ORDER, dtype=np.int64)


def _footprint_offsets(radius: int) -> NDArray[np.int64]:
    r = np.arange(-radius, radius + 1, dtype=np.int64)
    dx, dy = np.meshgrid(r, r, indexing="ij")
    return np.stack([dx.ravel(), dy.ravel()], axis=1)


def _seen_ids(ix: NDArray, iy: NDArray, offs: NDArray, shape: tuple[int, int]) -> NDArray:
    """Flat ids of the footprint cells around (ix, iy): shape ix.shape + (F,), -1 outside."""
    x = ix[..., None] + offs[:, 0]
    y = iy[..., None] + offs[:, 1]
    ok = (x >= 0) & (x < shape[0]) & (y >= 0) & (y < shape[1])
    return np.where(ok, x * shape[1] + y, -1)


@dataclass(frozen=True)
class _Tables:
    """Geometry of all 3^N sequences from heading h0, relative to the start cell.

    moves/heads/dx/dy (S, N); first_c (S, N): the centre cell is new (not the start or an
    earlier cell); first_s (S, N, F): footprint cell is new; comp_idx (S, N) into the
    unique (depth, dx_before, dy_before, heading_before, heading_after) combos u_* (U,).
    """

    moves: NDArray[np.int64]
    heads: NDArray[np.int64]
    dx: NDArray[np.int64]
    dy: NDArray[np.int64]
    first_c: NDArray[np.bool_]
    first_s: NDArray[np.bool_]
    comp_idx: NDArray[np.int64]
    u_n: NDArray[np.int64]
    u_dx: NDArray[np.int64]
    u_dy: NDArray[np.int64]
    u_h: NDArray[np.int64]
    u_h2: NDArray[np.int64]


def _first_mask(ids: NDArray[np.int64], n_prefix: int) -> NDArray[np.bool_]:
    """For ids (S, M) in time order: True where an id differs from all earlier ones;
    the first ``n_prefix`` columns (the start) are dropped from the result."""
    s, m = ids.shape
    order = np.argsort(ids, axis=1, kind="stable")  # equal ids keep time order
    srt = np.take_along_axis(ids, order, axis=1)
    dup = np.zeros((s, m), dtype=bool)
    dup[:, 1:] = srt[:, 1:] == srt[:, :-1]
    first = np.empty((s, m), dtype=bool)
    np.put_along_axis(first, order, ~dup, axis=1)
    return first[:, n_prefix:]


@lru_cache(maxsize=64)
def _tables(n_h: int, h0: int, radius: int) -> _Tables:
    moves = np.array(list(itertools.product(MOVE_ORDER, repeat=n_h)), dtype=np.int64)
    moves = moves.reshape(-1, n_h)
    heads = (h0 + np.cumsum(moves, axis=1)) % 8
    dx = np.cumsum(grid.DIRS[heads, 0], axis=1)
    dy = np.cumsum(grid.DIRS[heads, 1], axis=1)
    s = moves.shape[0]
    zero = np.zeros((s, 1), dtype=np.int64)
    big = 4 * n_h + 2 * radius + 8  # relative ids: encode (dx, dy) without collisions
    cx = np.concatenate([zero, dx], axis=1)
    cy = np.concatenate([zero, dy], axis=1)
    first_c = _first_mask((cx + big) * (2 * big + 1) + cy + big, 1)
    offs = _footprint_offsets(radius)
    f = offs.shape[0]
    sx = (cx[:, :, None] + offs[:, 0]).reshape(s, -1)
    sy = (cy[:, :, None] + offs[:, 1]).reshape(s, -1)
    first_s = _first_mask((sx + big) * (2 * big + 1) + sy + big, f).reshape(s, n_h, f)
    hb = np.concatenate([np.full((s, 1), h0, dtype=np.int64), heads[:, :-1]], axis=1)
    key = np.stack(
        [np.broadcast_to(np.arange(n_h), (s, n_h)), cx[:, :-1], cy[:, :-1], hb, heads], axis=-1
    ).reshape(-1, 5)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    out = _Tables(
        moves, heads, dx, dy, first_c, first_s, inv.reshape(s, n_h).astype(np.int64),
        *(np.ascontiguousarray(uniq[:, i]) for i in range(5)),
    )
    for a in (out.moves, out.heads, out.dx, out.dy, out.first_c, out.first_s, out.comp_idx):
        a.setflags(write=False)
    return out


class _Context:
    """Per-call data: gain maps, peers' claimed cells and planned states."""

    def __init__(self, cim: CIM, uav: int, state: UavState, peers: Mapping[int, Plan],
                 cfg: SearchConfig, n_h: int) -> None:
        self.cfg = cfg
        self.shape = cim.shape
        nx, ny = cim.shape
        self.cell_m = cim.cell_m
        self.offs = _footprint_offsets(cfg.footprint_radius_cells)
        # Gain maps only over the cells the horizon can reach.
        reach = n_h + cfg.footprint_radius_cells
        x0, x1 = max(0, state.ix - reach), min(nx, state.ix + reach + 1)
        y0, y1 = max(0, state.iy - reach), min(ny, state.iy + reach + 1)
        win = (slice(x0, x1), slice(y0, y1))
        maps = cell_gain_maps(cim.p[win], cim.s_a[win], cim.s_r[win], cfg)
        info, coop, coop_rep = (np.zeros((nx, ny)) for _ in range(3))
        for full, part in zip((info, coop, coop_rep), maps, strict=True):
            full[win] = part
        self.info, self.coop, self.coop_rep = (a.ravel() for a in (info, coop, coop_rep))
        self.w_comp = cfg.lambda_apf
        self.terminal: NDArray[np.float64] | None = None
        if cfg.terminal_weight > 0:
            self.terminal = cfg.terminal_weight * cim.relative_mass(
                cfg.terminal_sigma_cells).ravel()
        peer_plans = [peers[k] for k in sorted(peers) if k != uav]
        self.claimed_seen = np.zeros(nx * ny, dtype=bool)
        self.claimed_center = np.zeros(nx * ny, dtype=bool)
        xy, hh, side = [], [], []
        # A peer can only exert force if it may come within R of us during the horizon.
        near = cfg.apf_range_m + 2.0 * n_h * 1.5 * cim.cell_m
        for pp in peer_plans:
            states = [pp.state_at(cim.step + n) for n in range(n_h + 1)]
            fut = [st for t, st in zip(range(cim.step + 1, cim.step + n_h + 1), states[1:],
                                       strict=True) if t - pp.step <= len(pp)]
            if fut:
                fx = np.array([st.ix for st in fut], dtype=np.int64)
                fy = np.array([st.iy for st in fut], dtype=np.int64)
                ok = (fx >= 0) & (fx < nx) & (fy >= 0) & (fy < ny)
                self.claimed_center[fx[ok] * ny + fy[ok]] = True
                ids = _seen_ids(fx[ok], fy[ok], self.offs, self.shape).ravel()
                self.claimed_seen[ids[ids >= 0]] = True
            d0 = np.hypot(states[0].ix - state.ix, states[0].iy - state.iy) * cim.cell_m
            if d0 <= near:
                xy.append([(st.ix * cim.cell_m, st.iy * cim.cell_m) for st in states[:n_h]])
                hh.append([st.heading for st in states[:n_h]])
                side.append(1.0 if uav < pp.uav else -1.0)  # same-state tie-break
        self.peer_legs = PeerLegs.of(
            [[p.state_at(cim.step + m) for m in range(-1, n_h + 1)] for p in peer_plans],
            (state.ix, state.iy), n_h, (cfg.min_separation_m + cfg.separation_margin_m)
            / cim.cell_m)
        self.peer_xy = np.array(xy, dtype=np.float64).reshape(len(xy), n_h, 2)
        self.peer_h = np.array(hh, dtype=np.int64).reshape(len(hh), n_h)
        self.peer_side = np.array(side, dtype=np.float64).reshape(len(side), 1)

    def comp_value(self, n: NDArray, x: NDArray, y: NDArray, h: NDArray, h2: NDArray) -> NDArray:
        """``lambda_3 (1-alpha) J_c2`` for moves to heading ``h2`` from states (x, y, h) at
        depths ``n`` (all arrays (C,))."""
        out = np.zeros(x.shape)
        if self.peer_xy.shape[0] == 0 or self.w_comp == 0.0:
            return out
        pos = np.stack([x, y], axis=-1).astype(np.float64) * self.cell_m
        # Only states within R of some peer can feel a force (condition 1).
        d = pos[None, :, :] - self.peer_xy[:, n]
        near = np.any(d[..., 0] ** 2 + d[..., 1] ** 2 < self.cfg.apf_range_m**2, axis=0)
        if not near.any():
            return out
        i = np.flatnonzero(near)
        ni = n[i]
        force = competition_force(pos[i], h[i], self.peer_xy[:, ni], self.peer_h[:, ni],
                                  self.cfg, self.peer_side)
        out[i] = self.w_comp * competition_penalty(force, h2[i], self.cfg)
        return out


def plan(
    cim: CIM,
    uav: int,
    state: UavState,
    peers: Mapping[int, Plan],
    cfg: SearchConfig,
    *,
    horizon: int | None = None,
) -> Plan:
    """DMPC of §4.3: the best left/straight/right sequence for ``uav`` from ``state``.

    Maximises the summed index (eqs. 26-34, 38) given ``peers``' latest plans.
    ``horizon=1`` is the greedy one-step baseline; ``None`` uses ``cfg.horizon``.
    Raises :class:`PlanningError` if ``state`` is outside the viability kernel.
    """
    n_h = cfg.horizon if horizon is None else int(horizon)
    if n_h < 1:
        raise PlanningError(f"horizon must be >= 1, got {n_h}")
    nx, ny = cim.shape
    ix0, iy0, h0 = int(state.ix), int(state.iy), int(state.heading)
    if not (0 <= ix0 < nx and 0 <= iy0 < ny and 0 <= h0 < 8) or \
            not grid.viable_states(cim.shape)[ix0, iy0, h0]:
        raise PlanningError(
            f"UAV {uav} state ({ix0}, {iy0}, heading {h0}) is outside the viability kernel "
            f"of the {nx}x{ny} area"
        )
    st = UavState(ix0, iy0, h0)
    mask = cim.plan_mask
    viable = grid.viable_states(cim.shape, mask)
    if not viable[ix0, iy0, h0]:
        return transit_plan(cim, uav, st, n_h)
    ctx = _Context(cim, uav, st, peers, cfg, n_h)
    if n_h <= cfg.exhaustive_max_horizon:
        moves, cx, cy, heads, value = _exhaustive(ctx, st, n_h, viable)
    else:
        moves, cx, cy, heads, value = _beam(ctx, st, n_h, viable, int(cfg.beam_width))
    return Plan(
        uav=int(uav),
        step=int(cim.step),
        start=st,
        moves=moves,
        cells=np.stack([cx, cy], axis=1),
        headings=heads,
        value=value,
    )


def transit_plan(cim: CIM, uav: int, st: UavState, n_h: int) -> Plan:
    """Outside the search area's kernel (an operator just drew a smaller area): the
    shortest way in (:func:`autonomy.core.grid.transit_move`), then straight on, with no
    search value; the planner takes over once the UAV is inside."""
    x, y, h = st.ix, st.iy, st.heading
    moves, cells, heads = [], [], []
    for _ in range(n_h):
        m = grid.transit_move(x, y, h, cim.shape, cim.plan_mask)
        if m is None:
            raise PlanningError(f"UAV {uav} at ({x}, {y}, heading {h}) has no legal move")
        x2, y2, h2 = grid.step(x, y, h, m)
        x, y, h = int(x2), int(y2), int(h2)
        moves.append(m)
        cells.append((x, y))
        heads.append(h)
    return Plan(uav=int(uav), step=int(cim.step), start=st,
                moves=np.array(moves, dtype=np.int64), cells=np.array(cells, dtype=np.int64),
                headings=np.array(heads, dtype=np.int64), value=0.0)


def _exhaustive(ctx: _Context, st: UavState, n_h: int, viable: NDArray) -> tuple:
    """All 3^N sequences at once from the cached relative tables."""
    nx, ny = ctx.shape
    t = _tables(n_h, st.heading, ctx.cfg.footprint_radius_cells)
    x = st.ix + t.dx
    y = st.iy + t.dy
    inside = (x >= 0) & (x < nx) & (y >= 0) & (y < ny)
    ok = inside & viable[np.clip(x, 0, nx - 1), np.clip(y, 0, ny - 1), t.heads]
    idx = np.flatnonzero(ok.all(axis=1))
    if idx.size == 0:  # cannot happen from a viable state; kept as a guard
        raise PlanningError("no admissible sequence")
    x, y = x[idx], y[idx]
    # info term: each seen cell once, not the peers' claimed ones
    seen = _seen_ids(x, y, ctx.offs, ctx.shape)  # (S', N, F)
    valid = seen >= 0
    sid = np.where(valid, seen, 0)
    first = t.first_s[idx] & valid & ~ctx.claimed_seen[sid]
    v = np.sum(np.where(first, ctx.info[sid], 0.0), axis=2)
    # pheromone term
    cid = x * ny + y
    rep = ~t.first_c[idx] | ctx.claimed_center[cid]
    v += np.where(rep, ctx.coop_rep[cid], ctx.coop[cid])
    # competition term on the unique (depth, state, move) combos
    comp_u = ctx.comp_value(t.u_n, st.ix + t.u_dx, st.iy + t.u_dy, t.u_h, t.u_h2)
    v += comp_u[t.comp_idx[idx]]
    if ctx.peer_legs is not None:  # on the unique legs too
        ux0, uy0 = st.ix + t.u_dx, st.iy + t.u_dy
        conf_u = ctx.peer_legs.conflicts(t.u_n, ux0, uy0, ux0 + grid.DIRS[t.u_h2, 0],
                                         uy0 + grid.DIRS[t.u_h2, 1])
        conf_u = np.where(t.u_n < ctx.cfg.separation_legs, conf_u, 0)
        v -= SEPARATION_PENALTY * conf_u[t.comp_idx[idx]]
    w = ctx.cfg.discount ** np.arange(n_h, dtype=np.float64)
    score = 0.0 + w[0] * v[:, 0]  # the steps added in depth order, as the beam adds them
    for n in range(1, n_h):
        score = score + w[n] * v[:, n]
    if ctx.terminal is not None:
        score = score + ctx.cfg.discount**n_h * ctx.terminal[cid[:, -1]]
    b = int(np.argmax(score))
    i = int(idx[b])
    return (t.moves[i].copy(), x[b].copy(), y[b].copy(), t.heads[i].copy(), float(score[b]))


def _beam(ctx: _Context, st: UavState, n_h: int, viable: NDArray, width: int) -> tuple:
    """Depth-by-depth expansion of all partial plans at once, keeping the best ``width``."""
    nx, ny = ctx.shape
    px = np.array([st.ix], dtype=np.int64)
    py = np.array([st.iy], dtype=np.int64)
    ph = np.array([st.heading], dtype=np.int64)
    score = np.zeros(1, dtype=np.float64)
    hist_c = px * ny + py  # (B, n+1) centre cells so far, start included
    hist_c = hist_c[:, None]
    hist_s = _seen_ids(px, py, ctx.offs, ctx.shape)  # (B, (n+1) F)
    trail: list[tuple[NDArray, NDArray, NDArray, NDArray, NDArray]] = []
    weight = 1.0
    for n in range(n_h):
        par = np.repeat(np.arange(px.shape[0]), 3)
        mv = np.tile(_MOVES, px.shape[0])
        h2 = (ph[par] + mv) % 8
        x2 = px[par] + grid.DIRS[h2, 0]
        y2 = py[par] + grid.DIRS[h2, 1]
        inside = (x2 >= 0) & (x2 < nx) & (y2 >= 0) & (y2 < ny)
        ok = inside & viable[np.clip(x2, 0, nx - 1), np.clip(y2, 0, ny - 1), h2]
        par, mv, h2, x2, y2 = par[ok], mv[ok], h2[ok], x2[ok], y2[ok]
        if par.size == 0:  # cannot happen from a viable state; kept as a guard
            raise PlanningError(f"no admissible move at depth {n}")
        seen = _seen_ids(x2, y2, ctx.offs, ctx.shape)  # (C, F)
        hs = hist_s[par]
        first = ~np.any(seen[:, :, None] == hs[:, None, :], axis=2)
        valid = seen >= 0
        sid = np.where(valid, seen, 0)
        first &= valid & ~ctx.claimed_seen[sid]
        val = np.sum(np.where(first, ctx.info[sid], 0.0), axis=1)
        cid = x2 * ny + y2
        rep = np.any(hist_c[par] == cid[:, None], axis=1) | ctx.claimed_center[cid]
        val += np.where(rep, ctx.coop_rep[cid], ctx.coop[cid])
        val += ctx.comp_value(np.full(par.shape, n), px[par], py[par], ph[par], h2)
        if ctx.peer_legs is not None and n < ctx.cfg.separation_legs:
            val -= SEPARATION_PENALTY * ctx.peer_legs.conflicts(n, px[par], py[par], x2, y2)
        score = score[par] + weight * val
        hist_c = np.concatenate([hist_c[par], cid[:, None]], axis=1)
        hist_s = np.concatenate([hs, seen], axis=1)
        px, py, ph = x2, y2, h2
        weight *= ctx.cfg.discount
        if score.shape[0] > width:
            keep = np.sort(np.argsort(-score, kind="stable")[:width])
            par, mv, x2, y2, h2 = (a[keep] for a in (par, mv, x2, y2, h2))
            score = score[keep]
            hist_c, hist_s, px, py, ph = (a[keep] for a in (hist_c, hist_s, px, py, ph))
        trail.append((par, mv, x2, y2, h2))
    if ctx.terminal is not None:
        score = score + weight * ctx.terminal[px * ny + py]
    b = int(np.argmax(score))
    out = np.zeros((4, n_h), dtype=np.int64)
    for n in range(n_h - 1, -1, -1):
        par, mv, x2, y2, h2 = trail[n]
        out[:, n] = (mv[b], x2[b], y2[b], h2[b])
        b = int(par[b])
    return out[0], out[1], out[2], out[3], float(score.max())
