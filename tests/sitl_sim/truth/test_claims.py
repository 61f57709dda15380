"""Scoring the swarm's own claims against ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from sitl_sim.truth.claims import score_claims

CELL = 1000.0


def test_precision_recall_and_error_by_hand() -> None:
    # two targets over 3 steps: target 0 sits in cell (2, 2), target 1 moves east
    tracks = np.array([[[2500.0, 2500.0], [7500.0, 500.0]],
                       [[2500.0, 2500.0], [8500.0, 500.0]],
                       [[2500.0, 2500.0], [9500.0, 500.0]]])
    found = np.array([1, 2])
    claims = [(1, 2, 2),   # target 0 exactly: real, error 0
              (2, 8, 0),   # target 1 is in cell (9, 0) at step 2: one cell off, real
              (0, 5, 5)]   # nothing there: a false claim
    s = score_claims(claims, tracks, found, CELL)
    assert s["n_claims"] == 3 and s["n_real"] == 2
    assert s["precision"] == pytest.approx(2 / 3)
    assert s["recall"] == 1.0 and s["n_found_claimed"] == 2
    assert s["position_error_m"]["mean"] == pytest.approx(500.0)  # (0 + 1000) / 2
    assert s["position_error_m"]["max"] == pytest.approx(1000.0)


def test_no_claims_and_no_finds() -> None:
    tracks = np.zeros((2, 1, 2))
    s = score_claims([], tracks, np.array([-1]), CELL)
    assert s["precision"] is None and s["recall"] is None and s["position_error_m"] is None
    s = score_claims([], tracks, np.array([0]), CELL)
    assert s["recall"] == 0.0
