"""The messages the swarm sends to a vehicle: guided setpoints, DO_REPOSITION, COMMAND_LONG,
the companion computer's HEARTBEAT; and the text of a fixed-size MAVLink char field.

* :func:`position_target_global_int` -- ``SET_POSITION_TARGET_GLOBAL_INT``, frame
  ``MAV_FRAME_GLOBAL_RELATIVE_ALT_INT``, position-only type mask;
* :func:`do_reposition` -- ``MAV_CMD_DO_REPOSITION`` as ``COMMAND_INT`` (what ArduPlane wants).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocol.errors import MavlinkError

#: SET_POSITION_TARGET_* type mask using only x/y/z (ignore velocity, acceleration, yaw, rate)
POSITION_ONLY_TYPE_MASK = (
    mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
#: the bits that say "x/y/z are not used"
POSITION_IGNORE_BITS = (
    mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
COMPANION_COMPONENT = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
AUTOPILOT_COMPONENT = mavlink2.MAV_COMP_ID_AUTOPILOT1  # 1


def _deg_e7(deg: float, what: str, limit: float) -> int:
    if not math.isfinite(deg) or abs(deg) > limit:
        raise MavlinkError(f"{what} {deg!r} is not a valid angle (|x| <= {limit})")
    return int(round(deg * 1e7))


def position_target_global_int(
    target_system: int,
    target_component: int,
    lat_deg: float,
    lon_deg: float,
    rel_alt_m: float,
    *,
    time_boot_ms: int = 0,
) -> mavlink2.MAVLink_set_position_target_global_int_message:
    """A position-only guided setpoint, altitude relative to home (ArduPilot GUIDED)."""
    if not math.isfinite(rel_alt_m):
        raise MavlinkError(f"altitude {rel_alt_m!r} is not finite")
    return mavlink2.MAVLink_set_position_target_global_int_message(
        int(time_boot_ms) & 0xFFFFFFFF, target_system, target_component,
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POSITION_ONLY_TYPE_MASK,
        _deg_e7(lat_deg, "latitude", 90), _deg_e7(lon_deg, "longitude", 180), float(rel_alt_m),
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    )  # fmt: skip


def do_reposition(
    target_system: int,
    target_component: int,
    lat_deg: float,
    lon_deg: float,
    rel_alt_m: float,
    *,
    ground_speed_mps: float = -1.0,
    loiter_radius_m: float = 0.0,
    change_mode: bool = True,
) -> mavlink2.MAVLink_command_int_message:
    """``MAV_CMD_DO_REPOSITION`` as COMMAND_INT, frame GLOBAL_RELATIVE_ALT_INT.

    ``change_mode`` sets ``MAV_DO_REPOSITION_FLAGS_CHANGE_MODE`` so the autopilot switches
    to GUIDED itself. ArduPlane accepts DO_REPOSITION only as COMMAND_INT.
    """
    if not math.isfinite(rel_alt_m):
        raise MavlinkError(f"altitude {rel_alt_m!r} is not finite")
    flags = mavlink2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE if change_mode else 0
    return mavlink2.MAVLink_command_int_message(
        target_system, target_component, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink2.MAV_CMD_DO_REPOSITION, 0, 0,
        float(ground_speed_mps), float(flags), float(loiter_radius_m), math.nan,
        _deg_e7(lat_deg, "latitude", 90), _deg_e7(lon_deg, "longitude", 180), float(rel_alt_m),
    )  # fmt: skip


def companion_heartbeat() -> mavlink2.MAVLink_heartbeat_message:
    """The HEARTBEAT a companion computer sends (send it from component 191)."""
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
        mavlink2.MAV_STATE_ACTIVE, 3,
    )  # fmt: skip


def command_long(
    target_system: int, target_component: int, command: int, *params: float, confirmation: int = 0
) -> mavlink2.MAVLink_command_long_message:
    """A COMMAND_LONG with up to 7 params (missing ones are 0)."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    if len(p) != 7:
        raise MavlinkError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
    return mavlink2.MAVLink_command_long_message(
        target_system, target_component, command, confirmation, *p
    )


def text_of(field: bytes | str) -> str:
    """A fixed-size MAVLink char field (NUL padded) as text."""
    if isinstance(field, bytes):
        field = field.decode("utf-8", "replace")
    return field.split("\x00", 1)[0]
