"""The ground truth of one run drawn from its seed: targets, the prior report, rng streams.

``SeedSequence(seed).spawn(3)`` gives independent streams for the targets (placement and
motion), the report and the sensor. The fast simulation, the world process and the
launcher's mission (:func:`intel_of`) all draw from here, so a seed means the same world in
each.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from protocol.intel import IntelReport
from protocol.mission import ScenarioConfig
from sitl_sim.truth.targets import Targets, intelligence_report


def make_world(
    scenario: ScenarioConfig, seed: int
) -> tuple[Targets, NDArray[np.float64], np.random.Generator, np.random.Generator]:
    """Targets at the UAVs' entry, the t0 report, and the targets' and sensor's rngs."""
    ss_targets, ss_report, ss_sensor = np.random.SeedSequence(seed).spawn(3)
    rng_t = np.random.default_rng(ss_targets)
    rng_r = np.random.default_rng(ss_report)
    rng_s = np.random.default_rng(ss_sensor)
    targets = Targets.random(
        scenario.n_targets,
        scenario.area_m,
        rng_t,
        speed_mps=(scenario.target_speed_min_mps, scenario.target_speed_max_mps),
        heading_change_mean_s=scenario.heading_change_mean_s,
        heading_change_max_deg=scenario.heading_change_max_deg,
    )
    report = intelligence_report(targets, scenario.report_sigma_m, rng_r)
    targets.advance(scenario.report_age_s, rng_t)
    return targets, report, rng_t, rng_s


def intel_of(scenario: ScenarioConfig, seed: int) -> IntelReport:
    """The prior intelligence report of a simulated mission: :func:`make_world`'s report for
    ``seed``, taken ``report_age_s`` before the UAVs enter, with the area origin."""
    _targets, report, _rt, _rs = make_world(scenario, int(seed))
    return IntelReport.of(report, scenario.report_sigma_m, scenario.report_age_s,
                          origin=scenario.origin, seed=int(seed))
