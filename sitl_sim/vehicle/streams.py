"""The vehicle's streams: message ids, ArduPilot's stream groups, the rates a new link starts with.

ArduPilot streams messages in groups (:data:`STREAM_GROUPS`), each at the rate of a
``SRn_<group>`` parameter of the serial port, and REQUEST_DATA_STREAM sets a whole group;
the groups hold here what they hold in ArduPlane's and ArduCopter's ``GCS_Mavlink.cpp``
(``STREAM_*_msgs``), as far as this simulator sends their messages. EXTENDED_SYS_STATE and
HOME_POSITION are in no group: ArduPilot sends them on request (and HOME_POSITION when home
is set). A new link starts with

* :func:`default_intervals` (``stream_defaults = "sim"``): the ``rate_*`` fields of the
  configuration, the same on every link (HOME_POSITION and EXTENDED_SYS_STATE included);
* :func:`serial_intervals` (``stream_defaults = "ardupilot"``): its serial port's ``SRn_*``
  parameters, at ArduPilot 4.6's stock values (:data:`STOCK_STREAM_HZ`: a plane 1 Hz of
  every group on SERIAL0 and SERIAL1, a copter nothing).

Intervals are sim seconds per message id, 0 = off.
"""

from __future__ import annotations

from collections.abc import Callable

from protocol.mavlink import mavlink2
from sitl_sim.vehicle.config import VehicleConfig

M = mavlink2
# message ids of the streams
HB = M.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = M.MAVLINK_MSG_ID_SYS_STATUS
SYSTEM_TIME = M.MAVLINK_MSG_ID_SYSTEM_TIME
GPS_RAW = M.MAVLINK_MSG_ID_GPS_RAW_INT
ATTITUDE = M.MAVLINK_MSG_ID_ATTITUDE
GPI = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
VFR = M.MAVLINK_MSG_ID_VFR_HUD
HOME = M.MAVLINK_MSG_ID_HOME_POSITION
ESS = M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
AV = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
BATTERY = M.MAVLINK_MSG_ID_BATTERY_STATUS
MISSION_CURRENT = M.MAVLINK_MSG_ID_MISSION_CURRENT

#: ArduPilot's stream groups, for what we send: ``SRn_`` parameter suffix, REQUEST_DATA_STREAM
#: stream id, message ids (``STREAM_*_msgs`` of ArduPlane's and ArduCopter's GCS_Mavlink.cpp)
STREAM_GROUPS: tuple[tuple[str, int, tuple[int, ...]], ...] = (
    ("EXT_STAT", M.MAV_DATA_STREAM_EXTENDED_STATUS, (SYS_STATUS, GPS_RAW, MISSION_CURRENT)),
    ("POSITION", M.MAV_DATA_STREAM_POSITION, (GPI,)),
    ("EXTRA1", M.MAV_DATA_STREAM_EXTRA1, (ATTITUDE,)),
    ("EXTRA2", M.MAV_DATA_STREAM_EXTRA2, (VFR,)),
    ("EXTRA3", M.MAV_DATA_STREAM_EXTRA3, (SYSTEM_TIME, BATTERY)),
)
#: REQUEST_DATA_STREAM stream id -> message ids
DATA_STREAMS: dict[int, tuple[int, ...]] = {sid: ids for _, sid, ids in STREAM_GROUPS}
#: the serial ports with ``SRn_*`` parameters (SERIAL0: ground stations, and the UDP stream;
#: SERIAL1: the companion computer)
STREAM_SERIALS = (0, 1)
#: ArduPilot 4.6's stock ``SRn_*`` rate of every group (Hz), per frame: a stock ArduPlane
#: (``plane.parm``) streams 1 Hz of each on SERIAL0 and SERIAL1, a stock ArduCopter nothing
STOCK_STREAM_HZ = {"plane": 1, "copter": 0}
#: the messages that can stream, and the ones REQUEST_MESSAGE sends
STREAMED = (SYS_STATUS, GPS_RAW, ESS, GPI, ATTITUDE, VFR, SYSTEM_TIME, HOME, BATTERY,
            MISSION_CURRENT)
REQUESTABLE = (HB, *STREAMED, AV)


def default_intervals(cfg: VehicleConfig) -> dict[int, float]:
    """Message id -> stream interval in sim seconds (0 = off) a new link starts with."""
    c = cfg

    def iv(hz: float) -> float:
        return 1.0 / hz if hz > 0 else 0.0

    return {
        GPI: iv(c.rate_position_hz), ATTITUDE: iv(c.rate_attitude_hz),
        VFR: iv(c.rate_vfr_hud_hz), SYS_STATUS: iv(c.rate_status_hz),
        GPS_RAW: iv(c.rate_status_hz), ESS: iv(c.rate_status_hz),
        SYSTEM_TIME: iv(c.rate_system_time_hz), HOME: iv(c.rate_home_hz),
        BATTERY: iv(c.rate_status_hz), MISSION_CURRENT: iv(c.rate_status_hz),
    }  # fmt: skip


def stream_param(serial: int, group: str) -> str:
    """The name of serial port ``serial``'s rate parameter of ``group`` (``SR1_POSITION``)."""
    return f"SR{serial}_{group}"


def serial_intervals(rate_hz: Callable[[str], float], serial: int) -> dict[int, float]:
    """Message id -> stream interval (sim s, 0 = off) a new link on serial port ``serial``
    starts with, from its ``SRn_*`` rates (``rate_hz(name)``: a parameter's value, Hz)."""
    out: dict[int, float] = {}
    for group, _sid, ids in STREAM_GROUPS:
        hz = rate_hz(stream_param(serial, group))
        for mid in ids:
            out[mid] = 1.0 / hz if hz > 0 else 0.0
    return out
