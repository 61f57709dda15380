"""The prior an intelligence report gives the map (:class:`protocol.intel.IntelReport`).

Without a report the prior is the uniform background (:func:`prior_of` returns None).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autonomy.core.prediction import prior_from_report, spreads_from_report
from protocol.intel import IntelReport
from protocol.search import SearchConfig


@dataclass(frozen=True)
class Prior:
    """What an intel report gives the map: the prior map ``p`` (nx, ny) and, for the
    ``targets`` belief, each reported target's spread ``spreads`` (T, nx, ny)."""

    p: np.ndarray
    spreads: np.ndarray | None


def prior_of(intel: IntelReport | None, shape: tuple[int, int], cell_m: float,
             cfg: SearchConfig) -> Prior | None:
    """The prior of an intel report (None without one: the uniform background)."""
    if intel is None:
        return None
    xy, sigma, age = intel.report_xy_m, intel.sigma_m, intel.age_s
    spreads = (spreads_from_report(shape, cell_m, xy, sigma, age, cfg)
               if cfg.belief == "targets" else None)
    return Prior(prior_from_report(shape, cell_m, xy, sigma, age, cfg), spreads)
