"""Summary statistics of measured samples (latencies, decision times): percentiles.

The one implementation used by the agent's report, the launcher's report and the bench.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np


def percentiles(values: Iterable[float], qs: Sequence[float] = (50, 99)) -> dict[str, Any]:
    """``{"n", "p50", "p99", "max"}`` of the finite ``values`` (``p<q>`` for each of ``qs``).

    Non-finite samples are dropped; with none left every figure is None and ``n`` is 0.
    """
    v = np.asarray(list(values), dtype=np.float64)
    v = v[np.isfinite(v)]
    out: dict[str, Any] = {"n": int(v.size)}
    for q in qs:
        out[f"p{q:g}"] = float(np.percentile(v, q)) if v.size else None
    out["max"] = float(v.max()) if v.size else None
    return out
