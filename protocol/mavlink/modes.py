"""ArduPilot flight-mode numbers of Copter and Plane, and the vehicle kind of a MAV_TYPE.

From ``ArduCopter/mode.h`` and ``ArduPlane/mode.h``.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocol.errors import MavlinkError

COPTER_MODES: dict[str, int] = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15,
    "POSHOLD": 16, "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20,
    "SMART_RTL": 21, "FLOWHOLD": 22, "FOLLOW": 23, "ZIGZAG": 24, "SYSTEMID": 25,
    "AUTOROTATE": 26, "AUTO_RTL": 27,
}  # fmt: skip
PLANE_MODES: dict[str, int] = {
    "MANUAL": 0, "CIRCLE": 1, "STABILIZE": 2, "TRAINING": 3, "ACRO": 4, "FBWA": 5,
    "FBWB": 6, "CRUISE": 7, "AUTOTUNE": 8, "AUTO": 10, "RTL": 11, "LOITER": 12,
    "TAKEOFF": 13, "AVOID_ADSB": 14, "GUIDED": 15, "QSTABILIZE": 17, "QHOVER": 18,
    "QLOITER": 19, "QLAND": 20, "QRTL": 21, "QAUTOTUNE": 22, "QACRO": 23, "THERMAL": 24,
    "LOITER_ALT_QLAND": 25,
}  # fmt: skip
VEHICLE_KINDS = ("plane", "copter")


def mode_table(vehicle: str) -> dict[str, int]:
    """Mode name -> ArduPilot custom_mode for ``vehicle`` in ``("plane", "copter")``."""
    if vehicle == "plane":
        return PLANE_MODES
    if vehicle == "copter":
        return COPTER_MODES
    raise MavlinkError(f"unknown vehicle kind {vehicle!r}; expected one of {VEHICLE_KINDS}")


def mode_number(name: str, vehicle: str) -> int:
    """ArduPilot custom_mode number of mode ``name`` (case-insensitive)."""
    table = mode_table(vehicle)
    try:
        return table[name.upper()]
    except KeyError:
        raise MavlinkError(f"{vehicle} has no mode {name!r}; known: {sorted(table)}") from None


def mode_name(number: int, vehicle: str) -> str:
    """Mode name for an ArduPilot custom_mode number; ``"MODE(n)"`` if unknown."""
    for k, v in mode_table(vehicle).items():
        if v == number:
            return k
    return f"MODE({number})"


def vehicle_kind(mav_type: int) -> str:
    """``"copter"`` for multirotor MAV_TYPEs, otherwise ``"plane"``."""
    multirotor = {
        mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_TYPE_HEXAROTOR, mavlink2.MAV_TYPE_OCTOROTOR,
        mavlink2.MAV_TYPE_TRICOPTER, mavlink2.MAV_TYPE_COAXIAL, mavlink2.MAV_TYPE_HELICOPTER,
        mavlink2.MAV_TYPE_DODECAROTOR,
    }  # fmt: skip
    return "copter" if mav_type in multirotor else "plane"
