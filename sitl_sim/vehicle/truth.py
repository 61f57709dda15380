"""The vehicle's true pose as ``VehicleTruth`` over Zenoh, for the world process to sense from.

:class:`TruthPublisher` is the vehicle's pose hook when it is attached to the swarm
(``swarm vehicle --clock zenoh``): it publishes on ``truth/<instance>`` at ``--truth-hz`` of
*sim* time, plus at once on every decision point (guided target reached: the lockstep
hold's position), arming and mode change, stamped with the shared clock's time. Only this
module and the CLI know Zenoh; the vehicle itself does not.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import zenoh

from protocol.config import ConfigError
from protocol.messages import VehicleTruth, encode
from sitl_sim.vehicle.physics import VehiclePose

log = logging.getLogger(__name__)

#: default VehicleTruth rate, sim Hz: a sample every 20 m at 40 m/s, so a pass through a
#: 150 m sensing disk gives several samples
DEFAULT_TRUTH_HZ = 2.0


class TruthPublisher:
    """The vehicle's pose hook when attached to the swarm: ``VehicleTruth`` over Zenoh.

    Publishes on ``keys.truth(uav)`` every ``1/rate_hz`` s of sim time and at once on a
    decision point (``pose.reached``), an arming change or a mode change. Runs in the
    vehicle's thread; a failed put is counted and logged, never raised.
    """

    def __init__(self, session: Any, keys: Any, uav: int, rate_hz: float) -> None:
        if not rate_hz > 0:
            raise ConfigError(f"--truth-hz: {rate_hz} must be > 0")
        self.uav = int(uav)
        self.period_s = 1.0 / float(rate_hz)
        self.key = keys.truth(self.uav)
        self._pub = session.declare_publisher(
            self.key, congestion_control=zenoh.CongestionControl.BLOCK)
        self._next_t = -math.inf
        self._last_state: tuple[bool, int] | None = None
        self.published = 0
        self.errors = 0

    def wants(self, clock_s: float, reached: bool, armed: bool, custom_mode: int) -> bool:
        """Whether a pose at ``clock_s`` would be published (the vehicle builds it only then)."""
        if clock_s < 0:
            return False
        return (clock_s >= self._next_t - 1e-9 or reached
                or (armed, custom_mode) != self._last_state)

    def __call__(self, pose: VehiclePose) -> None:
        if not self.wants(pose.clock_s, pose.reached, pose.armed, pose.custom_mode):
            return
        state = (pose.armed, pose.custom_mode)
        due = pose.clock_s >= self._next_t - 1e-9
        gs = math.hypot(pose.vn_mps, pose.ve_mps)
        try:
            msg = VehicleTruth(
                uav=self.uav, sim_time_us=int(round(pose.clock_s * 1e6)),
                lat_e7=int(round(pose.lat_deg * 1e7)), lon_e7=int(round(pose.lon_deg * 1e7)),
                alt_m=pose.alt_m, heading_deg=_deg360(math.degrees(pose.yaw_rad)),
                course_deg=_deg360(math.degrees(math.atan2(pose.ve_mps, pose.vn_mps))
                                   if gs > 0.01 else math.degrees(pose.yaw_rad)),
                groundspeed_mps=gs, armed=pose.armed, flight_mode=pose.custom_mode)
            self._pub.put(encode(msg))
        except Exception as exc:  # a codec range error or zenoh.ZError: count, keep flying
            self.errors += 1
            if self.errors <= 5 or self.errors % 100 == 0:
                log.warning("truth publish failed (#%d): %s", self.errors, exc)
            return
        self.published += 1
        self._last_state = state
        if due:  # on the rate's own grid (no drift from the physics step), no bursts
            nxt = self._next_t + self.period_s
            self._next_t = nxt if nxt > pose.clock_s else pose.clock_s + self.period_s

    def close(self) -> None:
        try:
            self._pub.undeclare()
        except Exception:  # the session may already be closed
            pass


def _deg360(d: float) -> float:
    """``d`` in [0, 360) *after* the codec's float32 rounding (359.99999 rounds to 360)."""
    v = d % 360.0
    return 0.0 if v >= 359.99997 else v
