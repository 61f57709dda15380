"""The search methods compared in §5, behind one small interface.

* ``dmpc`` -- the paper's method: distributed MPC over the CIM with motion prediction;
  prior = the report propagated over the report's age (§3.3).
* ``dmpc-nopred`` -- the same planner and CIM with ``use_prediction=False``; its prior
  is the stale report (no spreading for the report's age) and the map never predicts.
* ``greedy`` -- one-step search: the same planner, CIM, prior and prediction as ``dmpc``
  but ``horizon=1``.
* ``lawnmower`` -- scanning beam: the area is split into equal vertical strips, one per
  UAV (:func:`protocol.mission.strips` uses the same split), and each UAV flies a
  boustrophedon over its strip. It ignores the prior and the map.

  Track pattern (chosen for coverage with a one-cell footprint): the tightest legal
  U-turn under the 45-degree constraint is four turns and shifts the UAV by 3
  columns, e.g. N at ``(x, ny-2)`` -> NE ``(x+1, ny-1)`` -> E ``(x+2, ny-1)`` ->
  SE ``(x+3, ny-2)`` -> S ``(x+3, ny-3)``, and every one of those cells is new.
  So the sweep uses track spacing 3 with tight turns (no wasted step), then
  interleaves a second and third pass on the columns in between, in alternating
  directions. Each connection between tracks is the cheapest legal path found by
  Dijkstra over ``(ix, iy, heading)`` states inside the strip (then the area), with
  a revisit costing extra, so it respects the turn limit and the area by
  construction. On the paper's scenario each UAV's 1000 steps visit ~987 distinct
  cells (coverage 0.463 of the 0.469 physical limit).

Every method exposes :meth:`Method.decide`, which returns a :class:`~autonomy.core.planner.Plan`
like the planner does, so the fast simulation and the agent run all four the same way.
"""

from __future__ import annotations

import dataclasses
import heapq
from collections.abc import Mapping, Sequence
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from autonomy.core import grid
from autonomy.core.area import area_strips
from autonomy.core.cim import CIM
from autonomy.core.planner import Plan, UavState, plan
from autonomy.core.prediction import prior_from_report, spreads_from_report
from autonomy.errors import PlanningError
from protocol.config import ConfigError
from protocol.search import SearchConfig

METHODS: tuple[str, ...] = ("dmpc", "dmpc-nopred", "lawnmower", "greedy")

#: extra cost, in steps, of flying over an already-covered cell in a lawnmower connection
REVISIT_COST = 2.0
#: lateral shift of the tightest 45-degree U-turn (four turns)
TRACK_SPACING = 3


class Method:
    """A search method: how it builds its map and how each UAV picks its next moves."""

    name: str = ""
    #: whether :meth:`decide` reads its peers' plans (a run need not gather them otherwise)
    uses_peers: bool = True
    #: whether :meth:`decide` reads the map's ``p`` (derived when first read on the
    #: ``targets`` belief: a run derives it before timing the decisions)
    reads_map: bool = True

    def __init__(self, cfg: SearchConfig) -> None:
        self.cfg = self.configure(cfg)

    def configure(self, cfg: SearchConfig) -> SearchConfig:
        """The SearchConfig this method's CIM and planner use (given the bench's)."""
        return cfg

    def prior(
        self,
        shape: tuple[int, int],
        cell_m: float,
        report_xy_m: NDArray[np.float64],
        sigma_m: float,
        elapsed_s: float,
    ) -> NDArray[np.float64] | None:
        """Prior probability map (nx, ny) from the report; None = uniform default."""
        return prior_from_report(shape, cell_m, report_xy_m, sigma_m, elapsed_s, self.cfg)

    def spreads(
        self,
        shape: tuple[int, int],
        cell_m: float,
        report_xy_m: NDArray[np.float64],
        sigma_m: float,
        elapsed_s: float,
    ) -> NDArray[np.float64] | None:
        """Each reported target's spread (T, nx, ny) for the ``targets`` belief (None on the
        ``cells`` belief, or for a method that ignores the report)."""
        if self.cfg.belief != "targets":
            return None
        return spreads_from_report(shape, cell_m, report_xy_m, sigma_m, elapsed_s, self.cfg)

    def reset(
        self, shape: tuple[int, int], starts: Sequence[UavState], steps: int,
        mask: NDArray[np.bool_] | None = None,
    ) -> None:
        """Called once before a search with every UAV's entry state, the step budget and
        the search area ``mask`` (nx, ny; None: the whole grid). The map-based methods
        keep to the area through the CIM (:meth:`~autonomy.core.cim.CIM.apply_area`)."""

    def decide(
        self, cim: CIM, uav: int, state: UavState, peers: Mapping[int, Plan]
    ) -> Plan:
        """UAV ``uav``'s plan from ``state`` at step ``cim.step``; execute ``moves[0]``."""
        raise NotImplementedError


class Dmpc(Method):
    """The paper's distributed MPC with motion prediction (§4.3)."""

    name = "dmpc"

    def __init__(self, cfg: SearchConfig, *, horizon: int | None = None) -> None:
        super().__init__(cfg)
        self.horizon = horizon

    def decide(self, cim: CIM, uav: int, state: UavState, peers: Mapping[int, Plan]) -> Plan:
        return plan(cim, uav, state, peers, self.cfg, horizon=self.horizon)


class DmpcNoPrediction(Dmpc):
    """Cooperative search without prediction: stale prior, no motion model."""

    name = "dmpc-nopred"

    def configure(self, cfg: SearchConfig) -> SearchConfig:
        return dataclasses.replace(cfg, use_prediction=False)


class Greedy(Dmpc):
    """One-step search on the same CIM (with prediction) and the same index."""

    name = "greedy"

    def __init__(self, cfg: SearchConfig, *, horizon: int | None = None) -> None:
        super().__init__(cfg, horizon=1)

    def configure(self, cfg: SearchConfig) -> SearchConfig:
        # One-step maximisation of the index (eq. 34): no MPC terminal value.
        return dataclasses.replace(cfg, terminal_weight=0.0)


class Lawnmower(Method):
    """Scanning beam: boustrophedon over one strip of columns per UAV; ignores the map.
    In a search area (``reset(..., mask)``) the strips split the area's columns
    (:func:`autonomy.core.area.area_strips`) and every track and connection keeps to the
    area's viability kernel (:func:`lawnmower_route`)."""

    name = "lawnmower"
    uses_peers = False
    reads_map = False

    def __init__(self, cfg: SearchConfig, *, horizon: int | None = None) -> None:
        super().__init__(cfg)
        self.horizon = int(horizon if horizon is not None else cfg.horizon)
        self._routes: dict[int, tuple[int, NDArray[np.int64]]] = {}
        self._strips: dict[int, tuple[int, int]] = {}
        self._shape: tuple[int, int] | None = None
        self._mask_key: bytes | None = None  # the area's mask as bytes (None: whole grid)
        self._steps = 0

    def configure(self, cfg: SearchConfig) -> SearchConfig:
        # Its map is bookkeeping only (confirmations, the final map); skip prediction.
        return dataclasses.replace(cfg, use_prediction=False)

    def prior(self, shape: tuple[int, int], cell_m: float, report_xy_m: NDArray[np.float64],
              sigma_m: float, elapsed_s: float) -> NDArray[np.float64] | None:
        return None

    def spreads(self, shape: tuple[int, int], cell_m: float, report_xy_m: NDArray[np.float64],
                sigma_m: float, elapsed_s: float) -> NDArray[np.float64] | None:
        return None

    def reset(self, shape: tuple[int, int], starts: Sequence[UavState], steps: int,
              mask: NDArray[np.bool_] | None = None) -> None:
        self._shape = (int(shape[0]), int(shape[1]))
        self._steps = int(steps)
        n = len(starts)
        if mask is None:
            self._mask_key = None
            self._strips = {
                i: ((i * self._shape[0]) // n, ((i + 1) * self._shape[0]) // n)
                for i in range(n)
            }
        else:
            m = np.ascontiguousarray(mask, dtype=bool)
            if m.shape != self._shape:
                raise PlanningError(f"lawnmower: area mask {m.shape} for a {self._shape} grid")
            self._mask_key = m.tobytes()
            self._strips = dict(enumerate(area_strips(m, n)))
        self._routes = {}
        for i, s in enumerate(starts):
            self._routes[i] = (0, _cached_route(self._shape, self._strips[i], _key(s), steps,
                                                self._mask_key))

    def decide(self, cim: CIM, uav: int, state: UavState, peers: Mapping[int, Plan]) -> Plan:
        shape = cim.shape
        if self._shape != shape or uav not in self._strips:
            raise PlanningError(f"lawnmower: reset() was not called for UAV {uav} on {shape}")
        step0, route = self._routes[uav]
        k = cim.step - step0
        need = self.horizon
        if not (0 <= k and k + need < len(route) and tuple(route[k]) == _key(state)):
            # Off the route (or past its end): re-plan the sweep from where the UAV is.
            budget = max(self._steps - cim.step, 0) + need + 1
            route = _cached_route(shape, self._strips[uav], _key(state), budget,
                                  self._mask_key)
            self._routes[uav] = (cim.step, route)
            k = 0
        seg = route[k : k + need + 1]
        moves = ((seg[1:, 2] - seg[:-1, 2] + 4) % 8 - 4).astype(np.int64)
        return Plan(
            uav=uav,
            step=cim.step,
            start=state,
            moves=moves,
            cells=seg[1:, :2].copy(),
            headings=seg[1:, 2].copy(),
        )


def _key(s: UavState) -> tuple[int, int, int]:
    return (int(s.ix), int(s.iy), int(s.heading))


def _connect(
    shape: tuple[int, int],
    cols: tuple[int, int],
    rows: tuple[int, int],
    start: tuple[int, int, int],
    goal: tuple[int, int, int],
    visited: NDArray[np.bool_],
    viable: NDArray[np.bool_] | None = None,
) -> list[int] | None:
    """Cheapest legal move sequence from state ``start`` to state ``goal`` (Dijkstra).

    Only cells with ``cols[0] <= ix < cols[1]`` and ``rows[0] <= iy <= rows[1]`` and
    states in the viability kernel are used. Step cost ``1 + REVISIT_COST`` on a visited
    cell, else 1. None if the goal is unreachable. ``viable`` (nx, ny, 8): the kernel the
    states must lie in (default: the whole grid's, ``grid.viable_states(shape)``).
    """
    a, b = cols
    r0, r1 = rows
    if viable is None:
        viable = grid.viable_states(shape)
    dirs = [(int(d[0]), int(d[1])) for d in grid.DIRS]
    dist = {start: 0.0}
    prev: dict[tuple[int, int, int], tuple[tuple[int, int, int], int]] = {}
    heap = [(0.0, start)]
    while heap:
        d, s = heapq.heappop(heap)
        if s == goal:
            moves: list[int] = []
            while s != start:
                s, m = prev[s]
                moves.append(m)
            return moves[::-1]
        if d > dist[s]:
            continue
        x, y, h = s
        for m in (-1, 0, 1):
            h2 = (h + m) % 8
            x2, y2 = x + dirs[h2][0], y + dirs[h2][1]
            if not (a <= x2 < b and r0 <= y2 <= r1) or not viable[x2, y2, h2]:
                continue
            s2 = (x2, y2, h2)
            d2 = d + 1.0 + (REVISIT_COST if visited[x2, y2] else 0.0)
            if d2 < dist.get(s2, np.inf):
                dist[s2] = d2
                prev[s2] = (s, m)
                heapq.heappush(heap, (d2, s2))
    return None


def column_order(strip: tuple[int, int], start_col: int) -> list[int]:
    """Order in which the lawnmower sweeps the columns of ``strip`` from ``start_col``.

    Pass 0: ``start_col, +3, +6, ...`` eastwards; then the other residues mod 3 in
    alternating directions; then any columns west of the start in the first residue.
    """
    a, b = strip
    order = list(range(start_col, b, TRACK_SPACING))
    seen = set(order)
    for k in range(1, TRACK_SPACING):
        r = (start_col + k) % TRACK_SPACING
        cols = sorted(
            (c for c in range(a, b) if c % TRACK_SPACING == r and c not in seen),
            reverse=(k % 2 == 1),
        )
        order += cols
        seen.update(cols)
    return order + sorted((c for c in range(a, b) if c not in seen), reverse=True)


def _longest_run(col: NDArray[np.bool_]) -> tuple[int, int] | None:
    """The first and last index of the longest run of True in ``col`` (None: no True)."""
    best: tuple[int, int] | None = None
    start = -1
    for k, v in enumerate([*col.tolist(), False]):
        if v and start < 0:
            start = k
        elif not v and start >= 0:
            if best is None or k - 1 - start > best[1] - best[0]:
                best = (start, k - 1)
            start = -1
    return best


def _track_rows(viable: NDArray[np.bool_], c: int,
                masked: bool) -> tuple[int, int, int, int] | None:
    """Rows ``(lo_up, hi_up, lo_down, hi_down)`` a track of column ``c`` runs over: heading
    north from ``lo_up`` to ``hi_up``, south from ``hi_down`` to ``lo_down``. On the whole
    grid ``(0, ny - 2, 1, ny - 1)``; in an area the longest runs of column ``c``'s states
    in the area's kernel ``viable`` (nx, ny, 8) heading north and south (None: no track)."""
    ny = viable.shape[1]
    if not masked:
        return 0, ny - 2, 1, ny - 1
    up, down = _longest_run(viable[c, :, 0]), _longest_run(viable[c, :, 4])
    if up is None or down is None:
        return None
    return up[0], up[1], down[0], down[1]


def lawnmower_route(
    shape: tuple[int, int],
    strip: tuple[int, int],
    start: tuple[int, int, int],
    n_steps: int,
    mask: NDArray[np.bool_] | None = None,
) -> NDArray[np.int64]:
    """States ``(n_steps + 1, 3)`` = (ix, iy, heading) of a boustrophedon over ``strip``.

    Row 0 is ``start``. Tracks run north-south over the strip's columns in
    :func:`column_order`; going north a track ends at ``iy = ny - 2``, going south at
    ``iy = 1`` (the last rows from which a U-turn stays inside). When every column has
    been swept the sweep starts over. In a search area ``mask`` (nx, ny) every state keeps
    to the area's viability kernel, and each column's track runs over its longest stretch
    of it (:func:`_track_rows`; a column without one is skipped). Raises PlanningError if
    no track can be reached.
    """
    nx, ny = int(shape[0]), int(shape[1])
    band = 6  # connections first search the rows near the edge they turn at
    masked = mask is not None
    viable = grid.viable_states((nx, ny), mask)
    visited = np.zeros((nx, ny), dtype=bool)
    x, y, h = (int(v) for v in start)
    if not viable[x, y, h]:
        where = "the area" if masked else str(shape)
        raise PlanningError(f"lawnmower: start state {start} is not viable in {where}")
    states = [(x, y, h)]
    visited[x, y] = True
    order = column_order(strip, x if strip[0] <= x < strip[1] else strip[0])
    rows_of = {c: _track_rows(viable, c, masked) for c in order}

    def apply(moves: Sequence[int]) -> None:
        nonlocal x, y, h
        for m in moves:
            h = (h + m) % 8
            x, y = x + int(grid.DIRS[h][0]), y + int(grid.DIRS[h][1])
            states.append((x, y, h))
            visited[x, y] = True

    while len(states) <= n_steps:
        progressed = False
        for c in order:
            if len(states) > n_steps:
                break
            tr = rows_of[c]
            if tr is None:
                continue
            lo_up, hi_up, lo_down, hi_down = tr
            up = y < (lo_up + hi_up + 2) / 2
            if up:
                goal, end_y = (c, min(lo_up + 2, hi_up), 0), hi_up
            else:
                goal, end_y = (c, max(hi_down - 2, lo_down), 4), lo_down
            if (x, y, h) != goal:
                tries: list[tuple[tuple[int, int], tuple[int, int]]] = []
                if not masked:
                    if y <= band and goal[1] <= band:
                        tries.append((strip, (0, band)))
                    if y >= ny - 1 - band and goal[1] >= ny - 1 - band:
                        tries.append((strip, (ny - 1 - band, ny - 1)))
                elif abs(y - goal[1]) <= band:
                    tries.append((strip, (max(min(y, goal[1]) - band, 0),
                                          min(max(y, goal[1]) + band, ny - 1))))
                tries += [(strip, (0, ny - 1)), ((0, nx), (0, ny - 1))]
                moves = None
                for cols, rows in tries:
                    moves = _connect((nx, ny), cols, rows, (x, y, h), goal, visited, viable)
                    if moves is not None:
                        break
                if moves is None:
                    continue
                apply(moves)
            apply([0] * max((end_y - y) if up else (y - end_y), 0))
            progressed = True
        if not progressed:
            raise PlanningError(f"lawnmower: no track of strip {strip} is reachable in {shape}")
        visited[:] = False  # a new sweep: every cell is equally worth revisiting
    out = np.asarray(states[: n_steps + 1], dtype=np.int64)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=64)
def _cached_route(
    shape: tuple[int, int], strip: tuple[int, int], start: tuple[int, int, int], n: int,
    mask_key: bytes | None = None,
) -> NDArray[np.int64]:
    mask = None if mask_key is None else np.frombuffer(mask_key, dtype=bool).reshape(shape)
    return lawnmower_route(shape, strip, start, n, mask)


_REGISTRY: dict[str, type[Method]] = {
    "dmpc": Dmpc,
    "dmpc-nopred": DmpcNoPrediction,
    "lawnmower": Lawnmower,
    "greedy": Greedy,
}


def make_method(name: str, cfg: SearchConfig, *, horizon: int | None = None) -> Method:
    """A fresh method instance by name (one of :data:`METHODS`).

    Raises :class:`protocol.config.ConfigError` for an unknown name (a bad config value).
    """
    try:
        cls = _REGISTRY[name]
    except KeyError:
        raise ConfigError(f"method: unknown {name!r}; known: {', '.join(METHODS)}") from None
    return cls(cfg, horizon=horizon)  # type: ignore[call-arg]
