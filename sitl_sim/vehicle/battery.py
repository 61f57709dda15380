"""The simulated battery: charge drawn over sim time, for SYS_STATUS and BATTERY_STATUS.

A constant-current model, enough for a ground station's battery display and failsafe
settings: ``idle_a`` on the ground, ``flying_a`` in the air (a plane's cruise, a copter's
hover), from ``BATT_CAPACITY`` (mAh). The voltage falls linearly from full to empty
(``cells`` x 4.2 V to ``cells`` x 3.5 V); the energy drawn is the voltage times the current,
summed. Stepped with ``dt_s`` by the server; no clock.
"""

from __future__ import annotations

from dataclasses import dataclass

#: volts per cell, full and empty
CELL_FULL_V = 4.2
CELL_EMPTY_V = 3.5


@dataclass
class Battery:
    """Charge (``consumed_mah``) and energy (``consumed_wh``) drawn from one battery, and what
    it reads as."""

    capacity_mah: float
    cells: int = 6
    idle_a: float = 0.5
    flying_a: float = 15.0
    consumed_mah: float = 0.0
    current_a: float = 0.0
    consumed_wh: float = 0.0

    def step(self, dt_s: float, armed: bool, airborne: bool) -> None:
        """Draw ``dt_s`` sim seconds of current."""
        self.current_a = self.flying_a if airborne else (self.idle_a * (2.0 if armed else 1.0))
        self.consumed_wh += self.voltage_v * self.current_a * dt_s / 3600.0
        self.consumed_mah += self.current_a * dt_s / 3.6

    @property
    def remaining_frac(self) -> float:
        """Charge left, 0..1."""
        if self.capacity_mah <= 0:
            return 1.0
        return max(0.0, 1.0 - self.consumed_mah / self.capacity_mah)

    @property
    def voltage_v(self) -> float:
        per_cell = CELL_EMPTY_V + (CELL_FULL_V - CELL_EMPTY_V) * self.remaining_frac
        return self.cells * per_cell
