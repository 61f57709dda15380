"""Ground-truth moving targets (§5) and the prior intelligence report (§3.3.1).

Targets move in continuous metres, ``x`` east and ``y`` north from the area's
south-west corner, at a constant speed drawn once per target. They reflect
specularly at the area's edges. At the events of a Poisson process (mean
interval ``heading_change_mean_s``) a target's course changes by an angle drawn
uniform in ``[-max, max]``. Time and randomness are injected: :meth:`Targets.advance`
takes ``dt_s`` and an rng, so the motion is deterministic from the rng's seed and
piecewise exact (no time-step error: events and reflections happen at their
exact times inside a step).

The class is shared by the fast simulation and the world process, so it stays a
small pure object over arrays.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sitl_sim.errors import SimError
from sitl_sim.truth.loops import grid_cells, move_segments


class Targets:
    """``T`` moving targets inside a ``width_m x height_m`` area.

    Attributes (all arrays shape ``(T,)`` unless noted):
    ``pos_m`` (T, 2) positions; ``course_rad`` course clockwise from north;
    ``speed_mps``; ``next_change_s`` time left until each target's next heading change;
    ``n_heading_changes`` how many Poisson heading changes each has had;
    ``t_s`` elapsed time since construction.
    """

    def __init__(
        self,
        pos_m: NDArray[np.float64],
        course_rad: NDArray[np.float64],
        speed_mps: NDArray[np.float64],
        area_m: tuple[float, float],
        *,
        heading_change_mean_s: float,
        heading_change_max_rad: float,
        rng: np.random.Generator,
    ) -> None:
        pos = np.array(pos_m, dtype=np.float64).reshape(-1, 2)
        n = pos.shape[0]
        self.area_m = (float(area_m[0]), float(area_m[1]))
        if self.area_m[0] <= 0 or self.area_m[1] <= 0:
            raise SimError(f"area must be positive, got {area_m}")
        if np.any(pos < 0) or np.any(pos[:, 0] > self.area_m[0]) or np.any(
            pos[:, 1] > self.area_m[1]
        ):
            raise SimError("target positions must lie inside the area")
        if heading_change_mean_s <= 0:
            raise SimError(f"heading_change_mean_s must be > 0, got {heading_change_mean_s}")
        self.pos_m = pos
        self.course_rad = np.array(course_rad, dtype=np.float64).reshape(n)
        self.speed_mps = np.array(speed_mps, dtype=np.float64).reshape(n)
        self.heading_change_mean_s = float(heading_change_mean_s)
        self.heading_change_max_rad = float(heading_change_max_rad)
        self.next_change_s = rng.exponential(self.heading_change_mean_s, size=n)
        self.n_heading_changes = np.zeros(n, dtype=np.int64)
        self.t_s = 0.0

    @classmethod
    def random(
        cls,
        n: int,
        area_m: tuple[float, float],
        rng: np.random.Generator,
        *,
        speed_mps: tuple[float, float] = (3.0, 5.0),
        heading_change_mean_s: float = 600.0,
        heading_change_max_deg: float = 180.0,
    ) -> Targets:
        """``n`` targets uniform over the area, uniform course, speed uniform in the range."""
        pos = rng.uniform((0.0, 0.0), area_m, size=(n, 2))
        course = rng.uniform(0.0, 2.0 * np.pi, size=n)
        speed = rng.uniform(speed_mps[0], speed_mps[1], size=n)
        return cls(
            pos,
            course,
            speed,
            area_m,
            heading_change_mean_s=heading_change_mean_s,
            heading_change_max_rad=np.deg2rad(heading_change_max_deg),
            rng=rng,
        )

    def __len__(self) -> int:
        return int(self.pos_m.shape[0])

    def advance(self, dt_s: float, rng: np.random.Generator) -> None:
        """Move every target for ``dt_s`` seconds, applying heading changes at their times."""
        if dt_s < 0:
            raise SimError(f"dt_s must be >= 0, got {dt_s}")
        left = np.full(len(self), float(dt_s))
        while True:  # a segment each, up to a target's next heading change (compiled)
            moved, due = move_segments(self.pos_m, self.course_rad, self.speed_mps,
                                       self.next_change_s, left, *self.area_m)
            if moved == 0:
                break
            if due.size:
                turn = rng.uniform(
                    -self.heading_change_max_rad, self.heading_change_max_rad, size=due.size
                )
                self.course_rad[due] = np.mod(self.course_rad[due] + turn, 2.0 * np.pi)
                self.next_change_s[due] = rng.exponential(self.heading_change_mean_s, due.size)
                self.n_heading_changes[due] += 1
        self.t_s += float(dt_s)

    def cells(self, cell_m: float, shape: tuple[int, int]) -> NDArray[np.int64]:
        """Grid cell ``(ix, iy)`` of each target, shape ``(T, 2)`` (the far edge -> last cell)."""
        return grid_cells(self.pos_m, float(cell_m), int(shape[0]), int(shape[1]))


def intelligence_report(
    targets: Targets, sigma_m: float, rng: np.random.Generator
) -> NDArray[np.float64]:
    """The prior report at t0: each target's position plus N(0, sigma^2) error per axis.

    Reported positions are clipped into the area. Shape ``(T, 2)``, metres.
    """
    err = rng.normal(0.0, sigma_m, size=targets.pos_m.shape) if sigma_m > 0 else 0.0
    rep = targets.pos_m + err
    rep[:, 0] = np.clip(rep[:, 0], 0.0, targets.area_m[0])
    rep[:, 1] = np.clip(rep[:, 1], 0.0, targets.area_m[1])
    return rep
