"""Which of a UAV's next legs pass near a peer's planned legs (the vertical-offset rule)."""

from __future__ import annotations

import numpy as np

from autonomy.core.planner import UavState
from autonomy.core.separation import PeerLegs, near_peers


def _s(x: int, y: int) -> UavState:
    return UavState(x, y, 0)


def test_head_on_in_one_column_then_turning_apart_is_near() -> None:
    """Paper seed 0, step 945 (planes came within 53 m): one UAV flies north up column 28
    to (28, 12) then north-east, the other south down it to (28, 13) then south-west. As cell
    legs they keep 0.7 cell apart; with avoid_near_m 1200 m (1.2 cells) the higher id is told
    to fly those legs at its vertical offset."""
    peer = [_s(28, 10), _s(28, 11), _s(28, 12), _s(29, 13), _s(30, 14)]  # steps k-1 .. k+3
    start, cells = _s(28, 14), np.array([[28, 13], [27, 12], [26, 11]])
    assert near_peers(1, start, cells, {0: peer}, 2, 1.2) == (0,)
    assert near_peers(1, start, cells, {0: peer}, 2, 0.5) == ()
    # far away: not near; itself is never a peer
    far = [_s(5, 5)] * 5
    assert near_peers(1, start, cells, {0: far}, 2, 1.2) == ()
    assert near_peers(1, start, cells, {1: peer}, 2, 1.2) == ()


def test_peer_legs_skip_peers_out_of_reach() -> None:
    assert PeerLegs.of([[_s(0, 0)] * 8], (40, 40), 6, 0.35) is None
    assert PeerLegs.of([[_s(41, 40)] * 8], (40, 40), 6, 0.0) is None  # no clearance asked
    pl = PeerLegs.of([[_s(41, 40)] * 8], (40, 40), 6, 0.35)
    assert pl is not None and pl.q.shape == (1, 8, 2)


def test_the_peers_left_out_have_no_conflict_with_any_own_leg() -> None:
    """of_cells keeps a peer only if one of its legs can come within the clearance of an own
    leg; every peer it leaves out has no conflict with any own leg of any plan."""
    rng = np.random.default_rng(11)
    n_h, clear = 6, 1.3
    steps = np.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if dx or dy])
    for _ in range(300):
        start = rng.integers(-12, 13, size=2)
        peer = np.cumsum(np.vstack([start, steps[rng.integers(0, 8, n_h + 1)]]), axis=0)
        kept = PeerLegs.of_cells(peer[None], (0, 0), n_h, clear)
        allp = PeerLegs(peer[None].astype(np.int64), clear)
        own = np.cumsum(np.vstack([[0, 0], steps[rng.integers(0, 8, n_h)]]), axis=0)
        c = allp.conflicts(np.arange(n_h), own[:-1, 0], own[:-1, 1], own[1:, 0], own[1:, 1])
        if kept is None:
            assert not c.any()
