"""The swarm's own claims scored against ground truth: precision, recall, position error.

Pure. A *claim* is a confirmed target the swarm reports (a cell at a step). It is **real**
when a true target lies within one cell of the claimed cell (Chebyshev distance <= 1 between
the target's cell and the claim's) at the claim's step; its position error is then the
distance from the claimed cell's centre to the nearest such target. **Precision** is the
fraction of claims that are real; **recall** the fraction of the targets truly found
(first detected by a sensor, the benchmark's ``targets_found``) that some real claim
names (matched to the nearest target).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray


def score_claims(claims: Sequence[tuple[int, int, int]], tracks_m: NDArray[np.float64],
                 found_step: NDArray[np.int64], cell_m: float) -> dict[str, Any]:
    """Score ``claims`` ``(step, ix, iy)`` against the targets' positions ``tracks_m``
    (S, T, 2) metres (x east, y north from the area's corner) at each step, with
    ``found_step`` (T,) the step each target was first truly detected (-1: never).

    Returns ``n_claims``, ``n_real``, ``precision`` (None without claims), ``n_found``,
    ``n_found_claimed``, ``recall`` (None when nothing was found) and the real claims'
    ``position_error_m`` (mean and max; None without real claims).
    """
    tracks = np.asarray(tracks_m, dtype=np.float64)
    found = np.asarray(found_step, dtype=np.int64)
    n_steps = tracks.shape[0]
    claimed: set[int] = set()
    errors: list[float] = []
    real = 0
    for step, ix, iy in claims:
        s = min(max(int(step), 0), n_steps - 1)
        pos = tracks[s]  # (T, 2)
        cx, cy = np.floor(pos[:, 0] / cell_m), np.floor(pos[:, 1] / cell_m)
        near = (np.abs(cx - ix) <= 1) & (np.abs(cy - iy) <= 1)
        if not near.any():
            continue
        real += 1
        centre = np.array([(ix + 0.5) * cell_m, (iy + 0.5) * cell_m])
        d = np.hypot(*(pos[near] - centre).T)
        k = int(np.flatnonzero(near)[int(np.argmin(d))])
        claimed.add(k)
        errors.append(float(d.min()))
    n_found = int(np.count_nonzero(found >= 0))
    n_found_claimed = len({k for k in claimed if found[k] >= 0})
    return {
        "n_claims": len(claims),
        "n_real": real,
        "precision": real / len(claims) if claims else None,
        "n_found": n_found,
        "n_found_claimed": n_found_claimed,
        "recall": n_found_claimed / n_found if n_found else None,
        "position_error_m": ({"mean": float(np.mean(errors)), "max": float(np.max(errors))}
                             if errors else None),
    }


def mean_or_none(values: Sequence[float | None]) -> float | None:
    """Mean of the values that exist (None if none does)."""
    v = [x for x in values if x is not None and not math.isnan(x)]
    return float(np.mean(v)) if v else None
