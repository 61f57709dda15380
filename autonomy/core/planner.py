"""Distributed MPC planner of §4.3 (eqs. 38-40, Algorithm 1).

Each UAV chooses the left/straight/right sequence ``U_i(k)`` of length ``N`` that
maximises its summed index (eq. 38) over the horizon, given the other UAVs' latest
broadcast plans ``X_-i(k)``; it executes the first move and re-plans every step
(receding horizon). :func:`plan` is one such local optimisation (eq. 40).

Search. Partial plans are expanded one depth at a time, all of them at once with
numpy (there is no Python loop over sequences, only over the ``N`` depths): at each
depth every partial plan gets its three children (``MOVE_ORDER``), children outside
the viability kernel ``grid.viable_states`` are dropped (eq. 40's state and terminal
constraints: every kept state has an infinite in-area continuation, so a plan never
leaves the area), and each child's step value is added. For ``N <=
cfg.exhaustive_max_horizon`` nothing else is pruned, so all feasible ones of the
``3^N`` sequences are scored and the best is exact. Longer horizons keep the
``cfg.beam_width`` best partial plans per depth (beam search; exact whenever
``beam_width >= 3^N``).

Step value of move ``n`` (eq. 34; weights in :class:`~protocol.search.SearchConfig`):

* the info term ``lambda_1 J_e + lambda_2 J_t`` (eqs. 26-28) summed over the sensor
  footprint at the new cell, counting **each cell once**: cells already seen earlier in
  the same plan (including at the current position, observed this step) and cells
  claimed by a peer's plan within the horizon (the peer will observe them) give 0;
* the pheromone term ``lambda_3 alpha J_c1`` (eq. 29) at the new cell; for a cell the
  plan or a peer already passes over only its negative (repulsive) part counts;
* the competition term ``lambda_apf J_c2`` (eqs. 30-32; eq. 34 weighs it ``lambda_3 (1 -
  alpha)``, the default of ``lambda_apf``, which makes it tunable on its own): the force
  from the peers' planned positions at the same time on the UAV's position before the
  move, valued along the move's direction, with eq. 32 shifted to be <= 0
  (:func:`autonomy.core.costs.competition_penalty`: raw eq. 32 rewards staying near a peer);
* separation (extension; the paper has none): a leg that passes closer than
  ``min_separation_m + separation_margin_m`` to a peer's planned leg of the step before, the
  same step or the step after (segments as sets of points: the UAVs' decisions are not in
  phase, so a time-exact test would miss a crossing) costs ``SEPARATION_PENALTY``: plans
  that keep clear of every peer always win, and where none can, the fewest conflicts do;

weighted by ``cfg.discount ** n`` (1 = eq. 38's plain sum). Optionally (extension,
``cfg.terminal_weight > 0``, off by default) a terminal value
``terminal_weight * CIM.relative_mass(terminal_sigma_cells)`` at the plan's last cell
lets target mass beyond the horizon guide the search. The planner scores the
map of the current step: within a horizon of a few steps (150 s at N = 6) targets
move ~0.6 cell, and the next prediction is applied by the CIM when it is due.

Ties are broken towards the first sequence in lexicographic order over
``MOVE_ORDER = (0, -1, +1)``: straight is preferred when moves are equally good.

Peers' plans. A peer's plan made at step ``s`` gives its position at step ``t`` as
``cells[t - s - 1]`` (its start for ``t <= s``); past the plan's end the peer is
assumed to stay at its last planned state. Plans of the UAV itself in ``peers`` are
ignored. Only the peers that can change the plan are weighed (``cfg.peer_locality``, the
default): those whose plan's bounding box (:attr:`Plan.box`) comes within
:func:`peer_reach_cells` of the start -- a peer farther away claims no cell the plan can
see, exerts no force on it and has no leg near its legs, so leaving it out gives the same
plan, and a decision's cost follows the number of peers near the UAV, not the swarm's size.
``peer_locality = False`` processes every peer (the all-peers rule, for comparisons). The
peers come as a :class:`PeerTable` (their plans' states in arrays, built once per step for
every UAV) or any mapping, which is turned into one; the near ones are found, and their
states read, in one compiled pass, so no Python work is done per peer.

Where the work is done: on the square window of cells the horizon can reach around the
start cell (half-width ``window_radius(N, r) = N + r``), not on the grid, with the
sequences' geometry, their unique states and legs cached per start heading
(:func:`_tables`); the competition force is computed once per unique state and the
separation once per unique leg.

Horizon: ``cfg.horizon = 6`` by default, the longest exhaustive horizon that keeps a
decision well inside the 5 ms p99 budget; with the information terms leading the index it
keeps the plans on fresh cells (the measurements, and the variants tried and not kept, are in
``docs/results/README.md``, *Search defaults*).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
from numpy.typing import NDArray

from autonomy.core import grid, kernels
from autonomy.core.cim import CIM
from autonomy.core.costs import (
    UNIT_DIRS,
    competition_limits,
    competition_penalty,
)
from autonomy.core.separation import SEPARATION_PENALTY, PeerLegs
from autonomy.errors import PlanningError
from protocol.search import SearchConfig

#: order in which a node's children are enumerated (ties go to the first)
MOVE_ORDER: tuple[int, int, int] = (0, -1, 1)
_MOVES = np.array(MOVE_ORDER, dtype=np.int64)


@dataclass(frozen=True)
class UavState:
    """Grid state of a UAV: cell and heading (0..7 clockwise from north)."""

    ix: int
    iy: int
    heading: int


@dataclass(frozen=True)
class Plan:
    """A UAV's plan made at decision step ``step`` from state ``start``.

    ``moves`` (N,) in {-1, 0, 1}; ``cells`` (N, 2) the cells reached after each move
    (``cells[n]`` is the position at step ``step + n + 1``); ``headings`` (N,) after
    each move; ``value`` the summed index of eq. 38 (for diagnostics).
    """

    uav: int
    step: int
    start: UavState
    moves: NDArray[np.int64]
    cells: NDArray[np.int64]
    headings: NDArray[np.int64]
    value: float = 0.0

    def __len__(self) -> int:
        return int(self.moves.shape[0])

    def shifted(self) -> Plan:
        """The same plan one step later (first move executed), for peers' use."""
        if len(self) == 0:
            raise PlanningError("cannot shift an empty plan")
        c, h = self.cells[0], self.headings[0]
        return Plan(
            uav=self.uav,
            step=self.step + 1,
            start=UavState(int(c[0]), int(c[1]), int(h)),
            moves=self.moves[1:].copy(),
            cells=self.cells[1:].copy(),
            headings=self.headings[1:].copy(),
            value=self.value,
        )

    def state_at(self, step: int) -> UavState:
        """Planned state at absolute decision ``step`` (start before, last state after)."""
        n = step - self.step
        if n <= 0 or len(self) == 0:
            return self.start
        i = min(n, len(self)) - 1
        return UavState(int(self.cells[i, 0]), int(self.cells[i, 1]), int(self.headings[i]))

    @cached_property
    def track(self) -> NDArray[np.int64]:
        """(N + 1, 3) int, read-only: the start, then the state after each move, as (ix, iy,
        heading); the state at step ``step + n`` (:meth:`state_at`) is ``track[clip(n, 0,
        N)]``. Computed once per plan."""
        s = self.start
        out = np.empty((len(self) + 1, 3), dtype=np.int64)
        out[0] = (s.ix, s.iy, s.heading)
        out[1:, :2] = np.asarray(self.cells, dtype=np.int64).reshape(-1, 2)
        out[1:, 2] = np.asarray(self.headings, dtype=np.int64)
        out.setflags(write=False)
        return out

    @cached_property
    def box(self) -> tuple[int, int, int, int]:
        """``(ix_min, ix_max, iy_min, iy_max)`` of the start and the planned cells: every
        state the plan gives (:meth:`state_at`, at any step) lies in it."""
        t = self.track
        lo, hi = t[:, :2].min(axis=0), t[:, :2].max(axis=0)
        return int(lo[0]), int(hi[0]), int(lo[1]), int(hi[1])


class PeerTable(Mapping[int, Plan]):
    """The peers' latest plans by UAV id, a read-only mapping, with every plan's states
    gathered into arrays once: ``ids`` (P,) the UAV ids ascending, ``steps`` (P,) and
    ``lens`` (P,) each plan's :attr:`Plan.step` and length, ``tracks`` (P, L + 1, 3) each
    plan's :attr:`Plan.track` (L the longest plan; a shorter track's last state repeats
    past its end). Built in O(P); a decision then finds its near peers and reads their
    states in one compiled pass over the arrays (:func:`autonomy.core.kernels.near_rows`),
    with no Python work per peer. Build one per step and hand it to every UAV's decision:
    :func:`plan` ignores a UAV's own plan in it. Any other mapping given to :func:`plan`
    is turned into one per call."""

    def __init__(self, plans: Mapping[int, Plan], *, shift: int = 0) -> None:
        """``shift`` 1: the table of every plan one step later (:meth:`Plan.shifted`, as a
        peer's plan broadcast at the previous step is read), built from the plans' own
        tracks; the shifted plans themselves are made only if read (0: the plans as they
        are)."""
        if shift not in (0, 1):
            raise PlanningError(f"peer table: shift {shift} must be 0 or 1")
        self._source = {int(u): plans[u] for u in sorted(plans)}
        self._plans: dict[int, Plan] = {} if shift else self._source
        for u, p in self._source.items():
            if p.uav != u:
                raise PlanningError(f"peer table: the plan under id {u} is UAV {p.uav}'s")
            if shift and len(p) == 0:
                raise PlanningError("cannot shift an empty plan")
        n_p = len(self._source)
        in_order = list(self._source.values())
        self.ids = np.fromiter(self._source, dtype=np.int64, count=n_p)
        lens = [len(p) - shift for p in in_order]
        self.steps = np.array([p.step + shift for p in in_order], dtype=np.int64)
        self.lens = np.array(lens, dtype=np.int64)
        longest = max(lens, default=0)
        tracks = [p.track[shift:] for p in in_order]
        if n_p and min(lens) == longest:  # plans of one length: one concatenation
            self.tracks = np.concatenate(tracks).reshape(n_p, longest + 1, 3)
        else:
            self.tracks = np.empty((n_p, longest + 1, 3), dtype=np.int64)
            for row, t in enumerate(tracks):
                self.tracks[row, :t.shape[0]] = t
                self.tracks[row, t.shape[0]:] = t[-1]
        for a in (self.ids, self.steps, self.lens, self.tracks):
            a.setflags(write=False)

    @classmethod
    def of(cls, peers: Mapping[int, Plan]) -> PeerTable:
        """``peers`` itself if it is a table, else a table of it."""
        return peers if isinstance(peers, PeerTable) else cls(peers)

    def __getitem__(self, uav: int) -> Plan:
        got = self._plans.get(uav)
        if got is None:
            got = self._source[uav].shifted()  # KeyError as a dict's for an unknown id
            self._plans[uav] = got
        return got

    def __iter__(self) -> Iterator[int]:
        return iter(self._source)

    def __len__(self) -> int:
        return len(self._source)


@lru_cache(maxsize=16)
def _footprint_offsets(radius: int) -> NDArray[np.int64]:
    """(F, 2) cell offsets of the sensor footprint, F = (2 radius + 1)^2; read-only."""
    r = np.arange(-radius, radius + 1, dtype=np.int64)
    dx, dy = np.meshgrid(r, r, indexing="ij")
    out = np.stack([dx.ravel(), dy.ravel()], axis=1)
    out.setflags(write=False)
    return out


def window_radius(n_h: int, radius: int) -> int:
    """Half-width (cells) of the square window around the start cell that holds every cell
    a plan of ``n_h`` moves can fly over or see with a footprint of ``radius``."""
    return int(n_h) + int(radius)


@dataclass(frozen=True)
class _Tables:
    """Geometry of all 3^N sequences from heading h0, relative to the start cell.

    moves/heads/dx/dy (S, N); first_c (S, N): the centre cell is new (not the start or an
    earlier cell); first_s (S, N, F): footprint cell is new; comp_idx (S, N) into the
    unique (depth, dx_before, dy_before, heading_before, heading_after) combos u_* (U,).
    Window ids (:class:`_Context`'s square window of half-width ``window_radius``, C order):
    win_c (S, N) of the centre cells, win_s (S, N, F) of the footprint cells, win_v (S, N)
    ``win_c * 8 + heads`` into the window's viability (W, W, 8); with a one-cell footprint
    (F = 1, where the footprint is the centre) win_fc (S, N) ``first_c * W^2 + win_c`` into
    the context's step values (:attr:`_Context.gain2`), else None. The combos' unique states
    (depth, dx, dy, heading) s_* (S_u,) with u_to_s (U,) (the competition force depends on
    the state only), and their unique legs (depth, dx, dy, heading after) l_* (L_u,) with
    u_to_l (U,) (the separation depends on the leg only).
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
    win_c: NDArray[np.int64]
    win_s: NDArray[np.int64]
    win_v: NDArray[np.int64]
    win_fc: NDArray[np.int64] | None
    s_n: NDArray[np.int64]
    s_dx: NDArray[np.int64]
    s_dy: NDArray[np.int64]
    s_h: NDArray[np.int64]
    u_to_s: NDArray[np.int64]
    l_n: NDArray[np.int64]
    l_dx: NDArray[np.int64]
    l_dy: NDArray[np.int64]
    l_h2: NDArray[np.int64]
    u_to_l: NDArray[np.int64]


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
    rw = window_radius(n_h, radius)
    w = 2 * rw + 1
    win_c = (dx + rw) * w + dy + rw
    win_s = (dx[:, :, None] + offs[:, 0] + rw) * w + dy[:, :, None] + offs[:, 1] + rw
    su, s_inv = np.unique(uniq[:, :4], axis=0, return_inverse=True)
    lu, l_inv = np.unique(uniq[:, [0, 1, 2, 4]], axis=0, return_inverse=True)
    def col(a: NDArray[np.int64], i: int) -> NDArray[np.int64]:
        return np.ascontiguousarray(a[:, i])

    out = _Tables(
        moves=moves, heads=heads, dx=dx, dy=dy, first_c=first_c, first_s=first_s,
        comp_idx=inv.reshape(s, n_h).astype(np.int64),
        u_n=col(uniq, 0), u_dx=col(uniq, 1), u_dy=col(uniq, 2), u_h=col(uniq, 3),
        u_h2=col(uniq, 4),
        win_c=win_c, win_s=win_s, win_v=win_c * 8 + heads,
        win_fc=first_c * (w * w) + win_c if f == 1 else None,
        s_n=col(su, 0), s_dx=col(su, 1), s_dy=col(su, 2), s_h=col(su, 3),
        u_to_s=s_inv.ravel().astype(np.int64),
        l_n=col(lu, 0), l_dx=col(lu, 1), l_dy=col(lu, 2), l_h2=col(lu, 3),
        u_to_l=l_inv.ravel().astype(np.int64),
    )
    for a in vars(out).values():  # cached: read-only, one compiled form each
        if a is not None:
            a.setflags(write=False)
    return out


def peer_reach_cells(cfg: SearchConfig, n_h: int, cell_m: float) -> float:
    """How far (cells, any norm) a peer's planned state can be from a UAV's start cell and
    still change the UAV's plan of ``n_h`` moves: the most of the three reaches -- its
    footprint over the UAV's window (the cells it claims), the competition force's range
    plus the UAV's moves before its last leg (a peer farther than ``apf_range_m + n
    sqrt 2`` cells at every depth n never pushes it), and the separation's
    clearance plus the UAV's moves -- and one cell of margin. A peer whose whole plan
    (:attr:`Plan.box`) is farther than this in either axis contributes nothing
    (:func:`near_peer_plans`)."""
    r = cfg.footprint_radius_cells
    claims = window_radius(n_h, r) + r
    apf = cfg.apf_range_m / cell_m + (n_h - 1) * math.sqrt(2.0)
    clear = (cfg.min_separation_m + cfg.separation_margin_m) / cell_m
    sep = (n_h + 1) * math.sqrt(2.0) + clear if clear > 0 else 0.0
    return max(float(claims), apf, sep) + 1.0


def near_peer_plans(uav: int, state: UavState, peers: Mapping[int, Plan],
                    reach_cells: float) -> list[Plan]:
    """The plans of ``peers`` (by UAV id, not ``uav``'s own) whose bounding box
    (:attr:`Plan.box`, every state the plan gives) comes within ``reach_cells`` of
    ``state``'s cell in both axes: the peers the planner weighs (the locality rule; the
    others' terms are all 0). Cost O(len(peers)) box tests in Python; the planner applies
    the same rule to a :class:`PeerTable` in one compiled pass
    (:func:`autonomy.core.kernels.near_rows`)."""
    out = []
    x, y = state.ix, state.iy
    for k in sorted(peers):
        if k == uav:
            continue
        pp = peers[k]
        x0, x1, y0, y1 = pp.box
        if x0 - reach_cells <= x <= x1 + reach_cells and y0 - reach_cells <= y <= y1 + reach_cells:
            out.append(pp)
    return out


class _Context:
    """Per-call data on the square window of half-width ``rw = window_radius(N, r)`` around
    the start cell (side ``w = 2 rw + 1``, flat C-order window ids; cells of the window
    outside the grid have no value and are not viable): the gain maps (``w * w``,) with
    the peers' claimed cells folded in, the window's viability (``w * w * 8``,), and the
    near peers' planned states for the competition and separation terms -- or, with
    ``fuse`` (the exhaustive search), a one-cell footprint, no terminal value and near
    peers, what the one-call decision reads instead (``fused``: the peer table, its near
    rows, the step, the grid's shape and the gain maps (w, w))."""

    def __init__(self, cim: CIM, uav: int, state: UavState, peers: Mapping[int, Plan],
                 cfg: SearchConfig, n_h: int, viable: NDArray[np.bool_],
                 fuse: bool = False) -> None:
        self.cfg = cfg
        self.uav = int(uav)
        self.shape = cim.shape
        nx, ny = cim.shape
        self.cell_m = cim.cell_m
        r = cfg.footprint_radius_cells
        self.offs = _footprint_offsets(r)
        rw = window_radius(n_h, r)
        w = 2 * rw + 1
        self.rw, self.w = rw, w
        self.x0, self.y0 = state.ix - rw, state.iy - rw  # grid cell of window cell (0, 0)
        gx0, gx1 = max(0, self.x0), min(nx, self.x0 + w)
        gy0, gy1 = max(0, self.y0), min(ny, self.y0 + w)
        win = (slice(gx0, gx1), slice(gy0, gy1))
        loc = (slice(gx0 - self.x0, gx1 - self.x0), slice(gy0 - self.y0, gy1 - self.y0))
        # costs.cell_gain_maps on the window, compiled
        info, coop, coop_rep = kernels.gain_window(
            cim.p, cim.s_a, cim.s_r, (self.x0, self.y0), w, cfg.p_d, cfg.p_f,
            cfg.lambda_entropy, cfg.lambda_target, cfg.lambda_coop * cfg.alpha_coop)
        vw = np.zeros((w, w, 8), dtype=bool)
        vw[loc] = viable[win]
        self.viable = vw.ravel()
        self.w_comp = cfg.lambda_apf
        self.terminal: NDArray[np.float64] | None = None
        if cfg.terminal_weight > 0:
            tw = np.zeros((w, w))
            tw[loc] = cfg.terminal_weight * cim.relative_mass(cfg.terminal_sigma_cells)[win]
            self.terminal = tw.ravel()
        table = PeerTable.of(peers)
        rows = kernels.near_rows(table.ids, table.lens, table.tracks, uav, (state.ix, state.iy),
                                 peer_reach_cells(cfg, n_h, cim.cell_m), cfg.peer_locality)
        self.n_peers = int(rows.shape[0])
        self.coop_rep = coop_rep.ravel()
        self.coop = coop.ravel()
        self.peer_legs: PeerLegs | None = None
        self.peer_cells = np.zeros((0, n_h, 2), dtype=np.int64)
        self.peer_h = np.zeros((0, n_h), dtype=np.int64)
        self.peer_side = np.zeros((0, 1))
        # with a one-cell footprint and no terminal value, the exhaustive search does the
        # near peers' set-up in its compiled call (kernels.peer_decision): kept for it here
        self.fused: tuple | None = None
        if self.n_peers and fuse and self.terminal is None and r == 0:
            self.fused = (table, rows, cim.step, cim.shape, info, coop, coop_rep)
            return
        if self.n_peers:
            self._peers(cim, uav, state, table, rows, n_h, info, coop, coop_rep)
        else:
            self.info = info.ravel()
            self.coop_new = self.coop
            self.claimed_center = np.zeros(w * w, dtype=bool)
        # a one-cell footprint's step value by (new cell?, window id): coop_rep, or info +
        # coop_new (the same sums as the general path's)
        self.gain2 = np.concatenate([self.coop_rep, self.info + self.coop_new])

    def _peers(self, cim: CIM, uav: int, state: UavState, table: PeerTable,
               rows: NDArray[np.int64], n_h: int, info: NDArray[np.float64],
               coop: NDArray[np.float64], coop_rep: NDArray[np.float64]) -> None:
        """The near peers' terms (the table's ``rows``), in one compiled call
        (:func:`autonomy.core.kernels.peer_context`): their states at steps k-1 .. k+N
        (``track[clip(k + m - pp.step, 0, N_pp)]``); the cells the plans claim at k+1 .. k+N
        (while the plans hold them) folded into the gain maps ``info``, ``coop``,
        ``coop_rep`` (w, w) -- info counts a cell seen by no peer, a claimed cell's
        pheromone only repels; the competition term's peers (a peer that can come within R:
        at depth n the UAV is at most n diagonal moves, n sqrt 2 cells, from its start; the
        all-peers rule's loose test: near enough at the start) with their planned positions
        at steps k .. k+N-1 and the same-state tie-break (the lower id yields to its
        right); and the separation's legs (:meth:`PeerLegs.of_cells`'s choice)."""
        cfg = self.cfg
        clear = (cfg.min_separation_m + cfg.separation_margin_m) / cim.cell_m
        info_p, coop_new, claimed_center, self.peer_cells, self.peer_h, side, q = \
            kernels.peer_context(table.ids, table.steps, table.lens, table.tracks, rows, uav,
                                 cim.step, self.shape, self.x0, self.y0, self.offs, info, coop,
                                 coop_rep, (state.ix, state.iy), cim.cell_m, n_h,
                                 cfg.apf_range_m, cfg.peer_locality, clear)
        self.peer_side = side.reshape(-1, 1)
        self.info = info_p.ravel()
        self.coop_new = coop_new.ravel()
        self.claimed_center = claimed_center.ravel()
        if q.shape[0]:
            self.peer_legs = PeerLegs(q, clear)

    def window_ids(self, x: NDArray, y: NDArray) -> NDArray[np.int64]:
        """Window ids of grid cells (x, y) that lie in the window (any shape)."""
        return (x - self.x0) * self.w + (y - self.y0)

    def comp_on_states(self, t: _Tables,
                       st: UavState) -> tuple[NDArray[np.int64], NDArray[np.float64], float]:
        """The competition term of the table's unique combos as ``(iu, pen, w)``: the combos
        ``iu`` whose state lies within R of a peer, eq. 32's penalty ``pen`` of each
        (:func:`autonomy.core.kernels.competition_penalties`, the force computed once per
        unique state and valued per combo's move) and the weight ``w``; the term is ``w
        pen`` there and 0 at the other combos (:meth:`comp_value`'s values)."""
        cfg = self.cfg
        cos_sector, heading_deg = competition_limits(cfg)
        iu, pen = kernels.competition_penalties(
            st.ix, st.iy, t.s_dx, t.s_dy, t.s_n, t.s_h, self.cell_m, self.peer_cells,
            self.peer_h, self.peer_side[:, 0], UNIT_DIRS, cfg.apf_range_m,
            cfg.apf_decay_per_m, cos_sector, heading_deg, cfg.apf_k, cfg.apf_k_collision,
            t.u_to_s, t.u_h2, cfg.apf_gamma0,
            _pair_table(self.cell_m, cfg.apf_range_m, cfg.apf_decay_per_m, cfg.apf_k,
                        cfg.apf_k_collision, cos_sector))
        return iu, pen, self.w_comp

    def comp_value(self, n: NDArray, x: NDArray, y: NDArray, h: NDArray, h2: NDArray) -> NDArray:
        """``lambda_3 (1-alpha) J_c2`` for moves to heading ``h2`` from states (x, y, h) at
        depths ``n`` (all arrays (C,))."""
        out = np.zeros(x.shape)
        if self.peer_cells.shape[0] == 0 or self.w_comp == 0.0:
            return out
        pos = np.stack([x, y], axis=-1).astype(np.float64) * self.cell_m
        _near, i, force = self._near_forces(pos, n, h)
        if i.size:
            out[i] = self.w_comp * competition_penalty(force, h2[i], self.cfg)
        return out

    def _near_forces(self, pos: NDArray, n: NDArray,
                     h: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """The competition force on the states at positions ``pos`` (S, 2, metres), depths
        ``n`` and headings ``h`` (S,) that lie within R of some peer: ``(near`` (S,) bool,
        ``i`` their indices, ``force`` (len(i), 2)). Only states within R of some peer can
        feel a force (condition 1), and only from the peers within R of one of them (the
        others' forces are all 0)."""
        cfg = self.cfg
        return kernels.competition_forces(
            pos, n, h, self.peer_cells.astype(np.float64) * self.cell_m, self.peer_h,
            self.peer_side[:, 0], UNIT_DIRS, cfg.apf_range_m, cfg.apf_decay_per_m,
            *competition_limits(cfg), cfg.apf_k, cfg.apf_k_collision)


def warm_up(shape: tuple[int, int], cfg: SearchConfig, *, horizon: int | None = None) -> None:
    """Build the planner's cached tables (the viability kernel of ``shape`` and the
    3^N-sequence geometry of every start heading) now rather than at the first decision
    with each heading: a build costs about ten planning calls, which an agent would
    otherwise pay inside eight of its decision-to-setpoint latencies. The map's compiled
    loops too (:func:`autonomy.core.kernels.warm_up`)."""
    n_h = cfg.horizon if horizon is None else int(horizon)
    if n_h < 1:
        raise PlanningError(f"horizon must be >= 1, got {n_h}")
    kernels.warm_up()
    grid.viable_states(shape)
    if n_h <= cfg.exhaustive_max_horizon:
        for h0 in range(8):
            _tables(n_h, h0, cfg.footprint_radius_cells)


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
    exhaustive = n_h <= cfg.exhaustive_max_horizon
    ctx = _Context(cim, uav, st, peers, cfg, n_h, viable, fuse=exhaustive)
    if exhaustive:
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


@lru_cache(maxsize=64)
def _leg_csr(n_h: int, h0: int, radius: int,
             n_legs: int) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], int]:
    """The unique legs of :func:`_tables` ``(n_h, h0, radius)`` grouped by start for the
    separation's compiled pass (:func:`autonomy.core.kernels.leg_csr`), built once."""
    t = _tables(n_h, h0, radius)
    return kernels.leg_csr(t.l_n, t.l_dx, t.l_dy, n_legs)


@lru_cache(maxsize=64)
def _conflict_lists(n_h: int, h0: int, radius: int, n_legs: int,
                    clear_cells: float) -> tuple[NDArray[np.int64], NDArray[np.int64], int]:
    """Which unique legs of :func:`_tables` ``(n_h, h0, radius)`` each peer leg conflicts
    with at this clearance (:func:`autonomy.core.kernels.conflict_lists`), built once."""
    t = _tables(n_h, h0, radius)
    table, r, r_near = PeerLegs.tables_of(clear_cells)
    return kernels.conflict_lists(table, r, r_near, t.l_h2, grid.DIRS,
                                  _leg_csr(n_h, h0, radius, n_legs), n_legs)


@lru_cache(maxsize=16)
def _pair_table(cell_m: float, range_m: float, decay_per_m: float, k: float, k_coll: float,
                cos_sector: float) -> kernels.PairTable:
    """The competition's pair terms by cell offset
    (:func:`autonomy.core.kernels.pair_table`), built once per set of parameters."""
    return kernels.pair_table(cell_m, range_m, decay_per_m, k, k_coll, cos_sector, UNIT_DIRS)


@lru_cache(maxsize=64)
def _all_rows(n: int) -> NDArray[np.int64]:
    """``arange(n)``, read-only (every sequence of a table)."""
    out = np.arange(n, dtype=np.int64)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=64)
def _discounts(discount: float, n_h: int) -> NDArray[np.float64]:
    """Eq. 38's weights ``discount ** n`` for the depths ``n = 0 .. n_h - 1``, read-only."""
    out = discount ** np.arange(n_h, dtype=np.float64)
    out.setflags(write=False)
    return out


def _exhaustive(ctx: _Context, st: UavState, n_h: int, viable: NDArray) -> tuple:
    """All 3^N sequences at once from the cached relative tables (window ids)."""
    t = _tables(n_h, st.heading, ctx.cfg.footprint_radius_cells)
    # the sequences whose every state can be flown (None: every state of the window can)
    found = kernels.viable_rows(ctx.viable, t.win_v)
    every = found is None
    idx = _all_rows(t.win_v.shape[0]) if found is None else found
    if idx.size == 0:  # cannot happen from a viable state; kept as a guard
        raise PlanningError("no admissible sequence")
    if ctx.fused is not None:  # near peers, a one-cell footprint: one compiled call
        b, value = _peer_decision(ctx, t, st, n_h, idx)
        return _sequence(t, st, int(idx[b]), value)
    comp = ctx.comp_on_states(t, st) if ctx.peer_cells.shape[0] and ctx.w_comp != 0.0 else None
    legs = ctx.peer_legs
    fill = None
    d = _discounts(ctx.cfg.discount, n_h)
    if t.win_fc is not None:  # one-cell footprint: info and pheromone in one look-up
        if comp is None and legs is None:
            if ctx.terminal is None:  # the best sequence straight from the look-up
                b, value = kernels.best_gathered(ctx.gain2, t.win_fc, idx, d, tree=True)
                return _sequence(t, st, int(idx[b]), value)
            v = ctx.gain2[t.win_fc if every else t.win_fc[idx]]
        else:  # read in the peer terms' pass
            v = np.empty((idx.size, n_h))
            fill = (ctx.gain2, t.win_fc)
    else:
        cid = t.win_c[idx]
        # info term: each seen cell once, not the peers' claimed ones (0 in ctx.info)
        v = np.sum(np.where(t.first_s[idx], ctx.info[t.win_s[idx]], 0.0), axis=2)
        # pheromone term: a cell the plan or a peer already passes over only repels
        v += np.where(t.first_c[idx], ctx.coop_new[cid], ctx.coop_rep[cid])
    if comp is not None or legs is not None:
        # the competition term on the unique (depth, state, move) combos, the separation on
        # the unique legs, added to the sequences' steps in one compiled pass (and, without a
        # terminal value, the best sequence chosen in it)
        n_legs = int(ctx.cfg.separation_legs)
        got = kernels.add_peer_terms(
            v, idx, t.comp_idx, comp, None if legs is None else (legs.q, *legs.table()), st.ix,
            st.iy, t.l_n, t.l_dx, t.l_dy, t.l_h2, grid.DIRS, t.u_n, t.u_to_l, n_legs,
            SEPARATION_PENALTY,
            _leg_csr(n_h, st.heading, ctx.cfg.footprint_radius_cells, n_legs), fill,
            None if ctx.terminal is not None else d,
            None if legs is None else _conflict_lists(n_h, st.heading,
                                                      ctx.cfg.footprint_radius_cells, n_legs,
                                                      legs.clear_cells))
        if got is not None:  # the best sequence from the same pass
            return _sequence(t, st, int(idx[got[0]]), got[1])
    if ctx.terminal is None:
        b, value = kernels.best_sequence(v, d)
        return _sequence(t, st, int(idx[b]), value)
    # the steps added in depth order, as the beam adds them, then the terminal value
    score = 0.0 + d[0] * v[:, 0]
    for n in range(1, n_h):
        score = score + d[n] * v[:, n]
    score = score + ctx.cfg.discount**n_h * ctx.terminal[t.win_c[idx, -1]]
    b = int(np.argmax(score))
    return _sequence(t, st, int(idx[b]), float(score[b]))


def _peer_decision(ctx: _Context, t: _Tables, st: UavState, n_h: int,
                   idx: NDArray[np.int64]) -> tuple[int, float]:
    """The best of the sequences ``idx`` with the near peers' terms
    (:func:`autonomy.core.kernels.peer_decision`: the same set-up, terms and choice as
    :meth:`_Context._peers` and the general path of :func:`_exhaustive`, in one call)."""
    assert ctx.fused is not None
    table, rows, k, shape, info, coop, coop_rep = ctx.fused
    return kernels.peer_decision(
        (table.ids, table.steps, table.lens, table.tracks), rows, ctx.uav, k, shape, ctx.x0,
        ctx.y0, info, coop, coop_rep, (st.ix, st.iy), idx,
        _peer_statics(ctx.cfg, ctx.cell_m, n_h, st.heading))


# _peer_statics's entries by (id(cfg), cell_m, n_h, h0), each with its cfg: a decision
# finds its own by the configuration object it holds, without hashing the configuration's
# fields (an entry whose cfg is another object of the same id is rebuilt)
_STATICS: dict[tuple[int, float, int, int], tuple[SearchConfig, kernels.PeerStatics]] = {}


def _peer_statics(cfg: SearchConfig, cell_m: float, n_h: int, h0: int) -> kernels.PeerStatics:
    """:class:`autonomy.core.kernels.PeerStatics` of a configuration, cell size, horizon
    and start heading, built once per configuration object."""
    key = (id(cfg), cell_m, n_h, h0)
    got = _STATICS.get(key)
    if got is not None and got[0] is cfg:
        return got[1]
    if len(_STATICS) >= 256:
        _STATICS.clear()
    out = _build_peer_statics(cfg, cell_m, n_h, h0)
    _STATICS[key] = (cfg, out)
    return out


def _build_peer_statics(cfg: SearchConfig, cell_m: float, n_h: int,
                        h0: int) -> kernels.PeerStatics:
    """:func:`_peer_statics`'s build: the configuration's terms, its cached tables (the
    sequences', the pair table, the separation's conflict tables and lists) and discounts."""
    cos_sector, heading_deg = competition_limits(cfg)
    clear = (cfg.min_separation_m + cfg.separation_margin_m) / cell_m
    radius = cfg.footprint_radius_cells
    n_legs = int(cfg.separation_legs)
    legs = csr = lists = None
    if clear > 0:
        legs = PeerLegs.tables_of(clear)
        csr = _leg_csr(n_h, h0, radius, n_legs)
        lists = _conflict_lists(n_h, h0, radius, n_legs, clear)
    t = _tables(n_h, h0, radius)
    if t.win_fc is None:
        raise PlanningError(f"the near peers' one-call decision needs a one-cell footprint; "
                            f"footprint_radius_cells is {radius}")
    return kernels.PeerStatics(
        offs=_footprint_offsets(radius), cell_m=cell_m, n_h=n_h, apf_range_m=cfg.apf_range_m,
        locality=cfg.peer_locality, w_comp=cfg.lambda_apf, cos_sector=cos_sector,
        heading_deg=heading_deg, decay_per_m=cfg.apf_decay_per_m, k=cfg.apf_k,
        k_coll=cfg.apf_k_collision, gamma0=cfg.apf_gamma0,
        pairs=_pair_table(cell_m, cfg.apf_range_m, cfg.apf_decay_per_m, cfg.apf_k,
                          cfg.apf_k_collision, cos_sector),
        clear_cells=clear, legs=legs, csr=csr, lists=lists, n_legs=n_legs,
        penalty=SEPARATION_PENALTY,
        seq=(t.s_dx, t.s_dy, t.s_n, t.s_h, t.u_to_s, t.u_h2, t.l_h2, t.u_n, t.u_to_l,
             t.comp_idx, t.win_fc),
        units=UNIT_DIRS, dirs=grid.DIRS, discounts=_discounts(cfg.discount, n_h))


def _sequence(t: _Tables, st: UavState, i: int, value: float) -> tuple:
    """Row ``i`` of the tables from ``st``: its moves, cells x and y, headings, and
    ``value``."""
    return (t.moves[i].copy(), st.ix + t.dx[i], st.iy + t.dy[i], t.heads[i].copy(), value)


def _beam(ctx: _Context, st: UavState, n_h: int, viable: NDArray, width: int) -> tuple:
    """Depth-by-depth expansion of all partial plans at once, keeping the best ``width``."""
    px = np.array([st.ix], dtype=np.int64)
    py = np.array([st.iy], dtype=np.int64)
    ph = np.array([st.heading], dtype=np.int64)
    score = np.zeros(1, dtype=np.float64)
    hist_c = ctx.window_ids(px, py)[:, None]  # (B, n+1) centre cells so far, start included
    offs = ctx.offs
    hist_s = ctx.window_ids(px[:, None] + offs[:, 0], py[:, None] + offs[:, 1])  # (B, F)
    trail: list[tuple[NDArray, NDArray, NDArray, NDArray, NDArray]] = []
    weight = 1.0
    for n in range(n_h):
        par = np.repeat(np.arange(px.shape[0]), 3)
        mv = np.tile(_MOVES, px.shape[0])
        h2 = (ph[par] + mv) % 8
        x2 = px[par] + grid.DIRS[h2, 0]
        y2 = py[par] + grid.DIRS[h2, 1]
        ok = ctx.viable[ctx.window_ids(x2, y2) * 8 + h2]
        par, mv, h2, x2, y2 = par[ok], mv[ok], h2[ok], x2[ok], y2[ok]
        if par.size == 0:  # cannot happen from a viable state; kept as a guard
            raise PlanningError(f"no admissible move at depth {n}")
        seen = ctx.window_ids(x2[:, None] + offs[:, 0], y2[:, None] + offs[:, 1])  # (C, F)
        hs = hist_s[par]
        first = ~np.any(seen[:, :, None] == hs[:, None, :], axis=2)
        val = np.sum(np.where(first, ctx.info[seen], 0.0), axis=1)
        cid = ctx.window_ids(x2, y2)
        rep = np.any(hist_c[par] == cid[:, None], axis=1)
        val += np.where(rep, ctx.coop_rep[cid], ctx.coop_new[cid])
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
        score = score + weight * ctx.terminal[ctx.window_ids(px, py)]
    b = int(np.argmax(score))
    out = np.zeros((4, n_h), dtype=np.int64)
    for n in range(n_h - 1, -1, -1):
        par, mv, x2, y2, h2 = trail[n]
        out[:, n] = (mv[b], x2[b], y2[b], h2[b])
        b = int(par[b])
    return out[0], out[1], out[2], out[3], float(score.max())
