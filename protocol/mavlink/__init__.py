"""MAVLink over pymavlink's generated ``ardupilotmega`` MAVLink 2 dialect: everything MAVLink
in the project goes through this package.

* :mod:`~protocol.mavlink.modes` -- ArduPilot flight-mode numbers of Copter and Plane;
* :mod:`~protocol.mavlink.commands` -- guided setpoints (``SET_POSITION_TARGET_GLOBAL_INT``,
  ``MAV_CMD_DO_REPOSITION``), ``COMMAND_LONG``, the companion computer's HEARTBEAT;
* :mod:`~protocol.mavlink.signing` -- MAVLink 2 signing keys and set-up;
* :mod:`~protocol.mavlink.link` -- :class:`MavLink`, one pymavlink ``MAVLink`` object per
  link: a parser that survives and counts every kind of bad input, and an encoder;
* :mod:`~protocol.mavlink.transport` -- :class:`MavConnection`, a non-blocking transport
  with MAVProxy's connection strings;
* :mod:`~protocol.mavlink.gcs` -- :class:`GroundStation`, a minimal scripted ground station.

The names below are re-exported so that ``from protocol import mavlink as pm`` gives the
whole toolbox (``pm.mode_number``, ``pm.MavConnection``, ``pm.mavlink2`` ...).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocol.errors import MavlinkError
from protocol.mavlink.commands import (
    AUTOPILOT_COMPONENT,
    COMPANION_COMPONENT,
    POSITION_IGNORE_BITS,
    POSITION_ONLY_TYPE_MASK,
    command_long,
    companion_heartbeat,
    do_reposition,
    position_target_global_int,
    text_of,
)
from protocol.mavlink.link import MavLink, MAVLinkMessage
from protocol.mavlink.modes import (
    COPTER_MODES,
    PLANE_MODES,
    VEHICLE_KINDS,
    mode_name,
    mode_number,
    mode_table,
    vehicle_kind,
)
from protocol.mavlink.signing import (
    SIGNING_EPOCH_UNIX_S,
    load_signing_key,
    setup_signing,
    signing_timestamp,
)
from protocol.mavlink.transport import MavConnection, parse_url

#: the dialect module; use its constants (``mavlink2.MAV_CMD_...``) and message classes
mav = mavlink2

__all__ = [
    "AUTOPILOT_COMPONENT", "COMPANION_COMPONENT", "COPTER_MODES", "PLANE_MODES",
    "POSITION_IGNORE_BITS", "POSITION_ONLY_TYPE_MASK", "SIGNING_EPOCH_UNIX_S", "VEHICLE_KINDS",
    "MAVLinkMessage", "MavConnection", "MavLink", "MavlinkError", "command_long",
    "companion_heartbeat", "do_reposition", "load_signing_key", "mav", "mavlink2", "mode_name",
    "mode_number", "mode_table", "parse_url", "position_target_global_int", "setup_signing",
    "signing_timestamp", "text_of", "vehicle_kind",
]  # fmt: skip
