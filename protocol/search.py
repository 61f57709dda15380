"""Every coefficient of the search method (§3-§4) in one frozen config object.

:class:`SearchConfig` holds the coefficients the paper names but leaves open
(and the few that an implementation must add: probability clamp, confirmation
threshold, pruning beam). Scenario values -- grid shape, cell size, step
duration, number of targets, report error, report age -- are *not* here; they
are arguments of the functions that need them. One decision step lasts
``step_s = cell_m / uav_speed_mps`` (1000 m / 40 m/s = 25 s by default).

Each field carries ``protocol.config.doc(meaning, unit, lo, hi)`` metadata, and
the comment above it says why the default was chosen (the measurements behind the
defaults are in ``docs/results/README.md``). :func:`protocol.mission.resolve_search` builds
the config of a scenario: its sensor model, its file's ``[search]`` table, then
``--search-set`` overrides.

Scales of the index terms at the defaults (useful when retuning the lambdas,
eq. 34): the expected entropy reduction ``J_e`` (eqs. 26-27) is about 0.0005 bit
on a background cell (p = 1e-4), 0.013 bit inside the predicted prior ring
(p ~ 4e-3) and 0.3 bit after one detection (p ~ 0.07); ``J_t`` (eq. 28) is
``p_f + (p_d - p_f) p``, i.e. 0.05 plus 0.0034 in the ring; ``J_c1`` (eq. 29) is
about +0.9 on a never-visited cell, -0.16 one step after a look and near 0 after
that (``T_0`` exceeds any mission, so a seen cell never attracts again); ``J_c2``
(eq. 32) lies in ``[1, exp(gamma_0 k)]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from protocol.config import ConfigError, doc


@dataclass(frozen=True)
class SearchConfig:
    """Coefficients of the CIM (§3), the index (§4.1-4.2) and the DMPC planner (§4.3)."""

    # --- sensor model (eq. 7) -------------------------------------------------------------
    # The benchmark's sensor: belief = truth.
    p_d: float = field(
        default=0.9, metadata=doc("detection probability p_d (eq. 7)", "", lo=0.0, hi=1.0)
    )
    p_f: float = field(
        default=0.05, metadata=doc("false-alarm probability p_f (eq. 7)", "", lo=0.0, hi=1.0)
    )
    # §2.1: the field of view is one grid cell.
    footprint_radius_cells: int = field(
        default=0,
        metadata=doc(
            "sensor footprint half-width; 0 = only the cell under the UAV (§2.1)",
            "cells",
            lo=0,
            hi=10,
        ),
    )

    # --- moving-target prediction (§3.3, eqs. 19-24) -----------------------------------------
    use_prediction: bool = field(
        default=True,
        metadata=doc("predict target motion (False = the 'dmpc-nopred' method)", ""),
    )
    # Mean of the benchmark's 3-5 m/s target speeds.
    target_speed_mps: float = field(
        default=4.0,
        metadata=doc("estimated target speed v-hat (eqs. 20-21)", "m/s", lo=0.0),
    )
    # 250 s = m * dt with the paper's m = 10 sub-steps of one decision step (25 s): the ring
    # radius v-hat * 250 s = 1 cell, so the ring is resolvable on the grid; predicting every
    # step would make the ring a sub-cell blur and cost 10x the convolutions.
    prediction_interval_s: float = field(
        default=250.0,
        metadata=doc(
            "time between two predictions (Delta-T = m dt of §3.3.2); the CIM rounds it to "
            "a whole number of decision steps (>= 1)",
            "s",
            lo=0.0,
            lo_open=True,
        ),
    )
    # The paper's m = 10.
    prediction_substeps: int = field(
        default=10,
        metadata=doc("m of eq. 19: sub-steps of white acceleration noise per interval", "",
                     lo=1, hi=1000),
    )
    # prediction.matched_accel_noise(4.0, 600, 250, 10, cell_m=1000): repeated predictions
    # spread a target as the benchmark's targets spread at a one-hour horizon (derivation in
    # autonomy.core.prediction).
    accel_noise_var: float = field(
        default=0.0109,
        metadata=doc("variance xi of the target's white acceleration noise (eq. 19)",
                     "m^2/s^4", lo=0.0),
    )
    # 72 headings (5 degrees) make the ring's cell integral smooth to < 1e-3.
    ring_headings: int = field(
        default=72,
        metadata=doc("headings averaged over for the ring-shaped kernel (Fig. 2b)", "",
                     lo=1, hi=3600),
    )

    # --- probability map (eq. 7) -------------------------------------------------------------
    # Prior floor: the report may be incomplete; 1e-4 x 6400 cells = 0.64 targets of mass,
    # small beside the 10 reported ones.
    prior_background_p: float = field(
        default=1e-4,
        metadata=doc("prior existence probability added everywhere", "", lo=0.0, hi=0.5),
    )
    # Clamp: probabilities never reach exactly 0 or 1, so a later detection/miss can always
    # move them (no lock-in) and the entropy of eq. 26 stays finite.
    p_min: float = field(
        default=1e-6, metadata=doc("lower probability clamp", "", lo=0.0, hi=0.5, lo_open=True)
    )
    p_max: float = field(
        default=0.999, metadata=doc("upper probability clamp", "", lo=0.5, hi=1.0, hi_open=True)
    )
    # Per-target: a detection takes its target's whole spread down, a miss
    # renormalises the spread (autonomy.core.belief); "cells" is eq. 7 cell by cell.
    belief: str = field(
        default="targets",
        metadata=doc("the probability map's model: 'targets' = one component per reported "
                     "target plus a background (autonomy.core.belief); 'cells' = eq. 7 per "
                     "cell as in the paper", "", choices=("targets", "cells")),
    )
    # Jumps every 10 steps make the map's mass move in bursts; one small kernel per step
    # spreads a target by the same variance per interval (prediction.step_kernel).
    prediction_every_step: bool = field(
        default=True,
        metadata=doc("predict on every decision step with the one-step kernel; False = "
                     "jump every prediction_interval_s with the interval kernel (eq. 24)", ""),
    )
    # About one loop back (8 steps of 25 s): the time within which a second look comes.
    confirm_horizon_s: float = field(
        default=200.0,
        metadata=doc("the confirmation evidence's motion model matches the targets' spread "
                     "over this time (prediction.evidence_kernel)", "s", lo=0.0, lo_open=True),
    )
    # A confirmed target's track gives about 1/(2 pi sigma^2) per cell; 0.01 gates a
    # new confirmation within ~1.5 cells of a track updated a few steps ago.
    track_gate: float = field(
        default=0.01,
        metadata=doc("probability a confirmed target's track gives a cell above which a "
                     "confirmation there is that target seen again, not a new one", "",
                     lo=0.0, hi=1.0, lo_open=True),
    )
    # Claims the swarm can trust: the evidence is calibrated, so about this share of the
    # confirmations are real. From a prior of ~4e-3 two detections give 0.56 and three 0.96;
    # one false alarm (0.07) never confirms (the paper's cell map used 0.5).
    confirm_p: float = field(
        default=0.9,
        metadata=doc("posterior at a detection above which the target is confirmed and "
                     "handed over", "", lo=0.0, hi=1.0, lo_open=True, hi_open=True),
    )
    # On: the horizon planner does not fly loops back to false alarms (~95 % of the
    # detections); measured in docs/results/README.md.
    handover_on_detection: bool = field(
        default=True,
        metadata=doc("hand over every detected cell (its probability of an unfound target is "
                     "~0 after a detection); False = only confirmed ones", ""),
    )
    # Above a single false alarm (0.07 from a prior cell), below a confirmation: two
    # detections of a cell (0.3-0.6) are worth a look back.
    revisit_p: float = field(
        default=0.2,
        metadata=doc("on the targets belief with handover_on_detection: where the "
                     "confirmation evidence of a recent detection reaches this, the planner's "
                     "map shows at least that evidence (it comes back for the confirming "
                     "look)", "", lo=0.0, hi=1.0),
    )
    # After hand-over the cell's mass is removed: back to the background level.
    handover_p: float = field(
        default=1e-4,
        metadata=doc("probability left in a cell whose target was confirmed and handed over",
                     "", lo=0.0, hi=0.5),
    )

    # --- uncertainty map (eq. 1) -------------------------------------------------------------
    # Halving per look: 3 looks leave 1/8 of the initial uncertainty.
    mu: float = field(
        default=0.5, metadata=doc("uncertainty descent factor mu (eq. 1)", "", lo=0.0, hi=1.0)
    )

    # --- pheromones (eqs. 2-6) ---------------------------------------------------------------
    # Attractant: an unvisited interior cell settles at s_a = (1-E_a) d_a / E_a = 0.9.
    attract_release: float = field(
        default=0.1,
        metadata=doc("attractant released per step by a cell not visited for T_0 (d_a)", "",
                     lo=0.0),
    )
    # Small: attractant spread into a visited cell would make it attractive again at once.
    attract_propagation: float = field(
        default=0.02,
        metadata=doc("attractant share spread to the 8 neighbours per step (G_a)", "",
                     lo=0.0, hi=1.0),
    )
    attract_evaporation: float = field(
        default=0.1,
        metadata=doc("attractant share evaporated per step (E_a)", "", lo=0.0, hi=1.0,
                     hi_open=True),
    )
    # Repulsion: one look releases 1.0; with E_r = 0.005 it halves in ~140 steps (~1 h, the
    # time over which the targets refill a searched track), so own and peers' tracks are
    # avoided that long (docs/results/README.md).
    repulse_release: float = field(
        default=1.0,
        metadata=doc("repulsion released per look (d_r, times n_xy of eq. 5)", "", lo=0.0),
    )
    # Small: repulsion spread to the neighbours would push tracks apart, while adjacent
    # tracks are what a one-cell footprint needs for coverage.
    repulse_propagation: float = field(
        default=0.02,
        metadata=doc("repulsion share spread to the 8 neighbours per step (G_r)", "",
                     lo=0.0, hi=1.0),
    )
    repulse_evaporation: float = field(
        default=0.005,
        metadata=doc("repulsion share evaporated per step (E_r)", "", lo=0.0, hi=1.0,
                     hi_open=True),
    )
    # Longer than any mission: only never-visited cells release attractant. With prediction
    # the probability map itself refills a searched cell; re-releasing attractant counted
    # that refill twice and pulled the UAVs back onto old tracks (docs/results/README.md).
    revisit_steps: int = field(
        default=1_000_000,
        metadata=doc("T_0: steps after a visit before a cell releases attractant again", "steps",
                     lo=0),
    )

    # --- performance index (eqs. 26-34) ------------------------------------------------------
    # The information terms lead (~0.2 per prior-ring cell against 0.045 for a fresh cell's
    # attractant, see the module docstring); the pheromone term mainly keeps plans off seen
    # cells. lambda_3 chosen on held-out seeds 100-159 (docs/results/README.md).
    lambda_entropy: float = field(
        default=10.0, metadata=doc("lambda_1: weight of J_e (eq. 34)", "1/bit", lo=0.0)
    )
    lambda_target: float = field(
        default=20.0, metadata=doc("lambda_2: weight of J_t (eq. 34)", "", lo=0.0)
    )
    lambda_coop: float = field(
        default=0.1, metadata=doc("lambda_3: weight of J_c (eq. 34)", "", lo=0.0)
    )
    alpha_coop: float = field(
        default=0.5,
        metadata=doc("alpha of eq. 33: J_c = alpha J_c1 + (1 - alpha) J_c2", "", lo=0.0, hi=1.0),
    )
    # The paper sums the horizon undiscounted (eq. 38).
    discount: float = field(
        default=1.0,
        metadata=doc("weight factor per plan step (1 = eq. 38's plain sum)", "", lo=0.0, hi=1.0,
                     lo_open=True),
    )

    # Extension (not in the paper): a terminal value for the MPC, the target mass around
    # the plan's end cell relative to the map's mean (CIM.relative_mass), so that prior
    # mass beyond the horizon guides the search. 0 = the paper's index exactly.
    terminal_weight: float = field(
        default=0.0,
        metadata=doc("weight of the terminal value (relative target mass near the plan's "
                     "end)", "", lo=0.0),
    )
    terminal_sigma_cells: float = field(
        default=10.0,
        metadata=doc("radius (Gaussian sigma) of the terminal value's target mass", "cells",
                     lo=0.5, hi=200.0),
    )

    # --- artificial potential field (eqs. 30-32) ---------------------------------------------
    apf_k: float = field(
        default=1.0, metadata=doc("k of eq. 30: competition force scale", "", lo=0.0)
    )
    # "if rho = 0 the constant k is changed to a larger number"
    apf_k_collision: float = field(
        default=3.0, metadata=doc("k of eq. 30 when rho = 0 (same cell)", "", lo=0.0)
    )
    # e-folding distance 2 km: the force matters within a couple of cells.
    apf_decay_per_m: float = field(
        default=5e-4, metadata=doc("alpha of eq. 30: force decay with distance", "1/m", lo=0.0)
    )
    apf_range_m: float = field(
        default=5000.0,
        metadata=doc("R of condition 1: maximum distance of a competing UAV", "m", lo=0.0),
    )
    apf_sector_deg: float = field(
        default=60.0,
        metadata=doc("theta of condition 1: half-angle of the forward sector", "deg",
                     lo=0.0, hi=180.0),
    )
    apf_heading_deg: float = field(
        default=45.0,
        metadata=doc("alpha_th of condition 2: maximum heading difference", "deg",
                     lo=0.0, hi=180.0),
    )
    apf_gamma0: float = field(
        default=1.0, metadata=doc("gamma_0 of eq. 32", "", lo=0.0)
    )
    # Eq. 34 weighs J_c2 by lambda_3 (1 - alpha), tying it to the pheromone term; its own
    # weight makes it tunable alone. The default is the paper's lambda_3 (1 - alpha) = 0.05.
    lambda_apf: float = field(
        default=0.05,
        metadata=doc("weight of the competition term J_c2 (eq. 34's lambda_3 (1 - alpha))", "",
                     lo=0.0),
    )

    # --- separation (extension: the paper has no collision avoidance) -------------------------
    min_separation_m: float = field(
        default=100.0,
        metadata=doc("the closest two UAVs may come; the world reports every approach closer "
                     "than this, and the agents' reactive layer acts at this distance plus "
                     "separation_margin_m", "m", lo=0.0),
    )
    separation_legs: int = field(
        default=30,
        metadata=doc("the planner keeps the first this many legs of a plan clear of the peers' "
                     "(later legs are re-planned before they are flown)", "legs", lo=0, hi=30),
    )
    separation_margin_m: float = field(
        default=250.0,
        metadata=doc("the planner keeps each planned leg min_separation_m + this from every "
                     "peer's planned legs one step before, at and after it (flight deviates "
                     "from the straight legs, and the UAVs' decisions are not in phase)", "m",
                     lo=0.0),
    )

    # --- DMPC planner (§4.3) -----------------------------------------------------------------
    # Most targets within the 5 ms p99 decision budget (docs/results/README.md).
    horizon: int = field(
        default=6, metadata=doc("MPC horizon N (eq. 38)", "steps", lo=1, hi=30)
    )
    # 3^8 = 6561 sequences are enumerated in full; longer horizons use a beam.
    exhaustive_max_horizon: int = field(
        default=8,
        metadata=doc("largest horizon enumerated in full; longer ones use beam search", "steps",
                     lo=1, hi=10),
    )
    peer_locality: bool = field(
        default=True,
        metadata=doc("the planner weighs only the peers whose plans come within reach of its "
                     "horizon (footprint, competition range, separation; the others' terms are "
                     "0, so the plans are the same); False = every peer's plan is processed "
                     "(the all-peers rule, for comparisons)", ""),
    )
    # 243 keeps N = 10 near the decision budget with the same plans as 729 on most maps.
    beam_width: int = field(
        default=243,
        metadata=doc("partial plans kept per depth by the beam search", "", lo=1, hi=100000),
    )

    def check(self) -> None:
        """Cross-field checks (called by :func:`protocol.config.load`)."""
        if not self.p_d > self.p_f:
            raise ConfigError(f"p_d: {self.p_d} must exceed p_f ({self.p_f})")
        if not self.p_min < self.p_max:
            raise ConfigError(f"p_min: {self.p_min} must be below p_max ({self.p_max})")
        if not self.p_min <= self.confirm_p <= self.p_max:
            raise ConfigError(f"confirm_p: {self.confirm_p} must lie in [p_min, p_max]")
        if not math.isfinite(self.apf_k_collision):
            raise ConfigError("apf_k_collision: must be finite")

    def __post_init__(self) -> None:
        # Direct construction validates too (load() also calls check()).
        self.check()
