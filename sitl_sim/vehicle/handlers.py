"""The vehicle's MAVLink services: what it answers to each message a peer sends.

:class:`Services` handles COMMAND_LONG/COMMAND_INT (every command is ACKed, unknown ones
UNSUPPORTED), SET_MODE, REQUEST_DATA_STREAM and SET/GET_MESSAGE_INTERVAL (per-link rates,
ArduPilot's results), REQUEST_MESSAGE, the parameter protocol, MAVFTP (NAKed: no files,
so MAVProxy falls back to PARAM_REQUEST_LIST at once), the mission protocol for mission,
fence and rally plans (:class:`~sitl_sim.vehicle.plan_transfer.PlanTransfer`),
MISSION_SET_CURRENT, TIMESYNC and companion setpoints (SET_POSITION_TARGET_GLOBAL_INT,
MISSION_ITEM_INT with ``current = 2``).
Messages addressed to another system are ignored (routing forwards them first).
Flight decisions are the autopilot's; what it returns is passed to :meth:`Host.act`
before the reply goes out, so a STATUSTEXT precedes its COMMAND_ACK.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import Any, Protocol

from protocol import mavlink as pm
from protocol.mavlink import mavlink2
from sitl_sim.vehicle.autopilot import Autopilot
from sitl_sim.vehicle.config import MAX_RATE_HZ
from sitl_sim.vehicle.events import Events
from sitl_sim.vehicle.links import Link
from sitl_sim.vehicle.params import ParamTable
from sitl_sim.vehicle.plan_transfer import PlanTransfer
from sitl_sim.vehicle.streams import AV, DATA_STREAMS, HB, REQUESTABLE, STREAMED

M = mavlink2


class Host(Protocol):
    """What the services need from the vehicle that runs them (the server)."""

    sysid: int
    compid: int
    autopilot: Autopilot
    params: ParamTable

    def send_to(self, lk: Link, msg: Any) -> None: ...

    def peers(self) -> list[Link]: ...

    def active_peers(self) -> list[Link]: ...

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO, *,
                   key: str | None = None, min_gap_s: float = 1.0) -> None: ...

    def act(self, events: Events) -> bool: ...

    def now_s(self) -> float: ...

    def build(self, mid: int) -> Any: ...

    def default_intervals(self, lk: Link) -> dict[int, float]: ...

    def wall_s(self) -> float: ...

    def plan_changed(self, mtype: int) -> None: ...

    def mission_current(self) -> None: ...


class Services:
    """The MAVLink message handlers of one vehicle (see the module docstring)."""

    def __init__(self, host: Host) -> None:
        self.host = host
        self.ap = host.autopilot
        self.params = host.params
        self.commands_handled = 0
        self.transfer = PlanTransfer(host, self.ap.plans, on_change=host.plan_changed)
        tr = self.transfer
        self._by_id: dict[int, Callable[[Link, Any], None]] = {
            M.MAVLINK_MSG_ID_COMMAND_LONG: self._command_long,
            M.MAVLINK_MSG_ID_COMMAND_INT: self._command_int,
            M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: self._request_data_stream,
            M.MAVLINK_MSG_ID_SET_MODE: self._set_mode,
            M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._param_request_list,
            M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._param_request_read,
            M.MAVLINK_MSG_ID_PARAM_SET: self._param_set,
            M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL: self._ftp,
            M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._to_us(tr.request_list),
            M.MAVLINK_MSG_ID_MISSION_REQUEST_INT: self._to_us(tr.request_item),
            M.MAVLINK_MSG_ID_MISSION_REQUEST: self._to_us(tr.request_item),
            M.MAVLINK_MSG_ID_MISSION_COUNT: self._to_us(tr.count),
            M.MAVLINK_MSG_ID_MISSION_ITEM: self._to_us(tr.item),
            M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._to_us(tr.clear_all),
            M.MAVLINK_MSG_ID_MISSION_WRITE_PARTIAL_LIST: self._to_us(tr.write_partial),
            M.MAVLINK_MSG_ID_MISSION_SET_CURRENT: self._to_us(self._mission_set_current),
            M.MAVLINK_MSG_ID_TIMESYNC: self._timesync,
            M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: self._setpoint,
            M.MAVLINK_MSG_ID_MISSION_ITEM_INT: self._mission_item_int,
        }

    def handle(self, lk: Link, msg: Any) -> None:
        """Answer ``msg`` from peer ``lk`` (raises only on a bug; the caller logs it)."""
        h = self._by_id.get(msg.get_msgId())
        if h is not None:
            h(lk, msg)

    def _to_us(self, h: Callable[[Link, Any], None]) -> Callable[[Link, Any], None]:
        """``h`` for messages addressed to this vehicle's autopilot (or to everyone)."""
        def handler(lk: Link, msg: Any) -> None:
            if self._for_us(msg.target_system, msg.target_component):
                h(lk, msg)
        return handler

    def _for_us(self, ts: int, tc: int | None = None) -> bool:
        host = self.host
        return ts in (0, host.sysid) and (tc is None or tc in (0, host.compid))

    # ------------------------------------------------------------------ commands
    def _command_long(self, lk: Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(lk, msg, msg.command, p, None)

    def _command_int(self, lk: Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._command(lk, msg, msg.command, p, msg.frame)

    def _command(self, lk: Link, msg: Any, cmd: int, p: tuple, frame: int | None) -> None:
        ap, host = self.ap, self.host
        self.commands_handled += 1
        result = M.MAV_RESULT_UNSUPPORTED
        events: Events = ()
        after: Any = None
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            result, events = ap.arm(p[0], p[1])
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            result, events = ap.set_mode(int(p[1]) if math.isfinite(p[1]) else -1)
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            result, events = ap.takeoff(p[6])
        elif cmd == M.MAV_CMD_DO_REPOSITION and frame is not None:
            result, events = ap.guided.reposition(p, frame)  # COMMAND_LONG: UNSUPPORTED (4.5+)
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result, events = ap.set_mode(ap.modes["RTL"])
        elif cmd == M.MAV_CMD_NAV_LAND:
            result, events = ap.land()
        elif cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            result, events = ap.set_mode(ap.modes["LOITER"])
        elif cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            result, events = ap.change_speed(p[0], p[1], p[2])
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(lk, p[0], p[1])
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            # ArduPilot: MESSAGE_INTERVAL before the ACK; 0 for a message it has not, with FAILED
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid in STREAMED or mid == HB:
                iv = 1.0 if mid == HB else lk.interval.get(mid, 0.0)
                result = M.MAV_RESULT_ACCEPTED
                host.send_to(lk, M.MAVLink_message_interval_message(
                    mid, round(iv * 1e6) if iv > 0 else -1))
            else:
                result = M.MAV_RESULT_FAILED
                host.send_to(lk, M.MAVLink_message_interval_message(max(mid, 0) & 0xFFFF, 0))
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            # ArduPilot: ACCEPTED for every message it has, sent when available (HOME_POSITION
            # once home is set); FAILED for the others
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid in REQUESTABLE:
                after = host.build(mid)
                result = M.MAV_RESULT_ACCEPTED
            else:
                result = M.MAV_RESULT_FAILED
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, after = M.MAV_RESULT_ACCEPTED, host.build(AV)
        elif cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = int(p[0]) if math.isfinite(p[0]) else -1
            ok = self._set_current(seq, announce=False)
            result = M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_DENIED
        elif cmd == M.MAV_CMD_GET_HOME_POSITION:
            after = host.build(M.MAVLINK_MSG_ID_HOME_POSITION)
            result = M.MAV_RESULT_ACCEPTED if after is not None else M.MAV_RESULT_FAILED
        if events:
            host.act(events)
        host.send_to(lk, M.MAVLink_command_ack_message(
            cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
        if after is not None:
            host.send_to(lk, after)
        if cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT and result == M.MAV_RESULT_ACCEPTED:
            host.mission_current()  # after the ACK, as ArduPilot

    def _set_interval(self, lk: Link, p1: float, p2: float) -> int:
        """SET_MESSAGE_INTERVAL on ``lk``, as ``GCS_MAVLINK::set_message_interval``: a
        message it does not send DENIED (with a text), -1 off, 0 the link's default, any
        other interval below 1 ms (negative ones too) the fastest (here 50 Hz)."""
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return M.MAV_RESULT_DENIED
        mid = int(p1)
        if mid == HB:
            return M.MAV_RESULT_ACCEPTED
        if mid not in STREAMED:
            self.host.statustext(f"No ap_message for mavlink id ({mid})",
                                 key="no-ap-message", min_gap_s=0.0)
            return M.MAV_RESULT_DENIED
        us = int(p2)
        if us == -1:
            lk.interval[mid] = 0.0
        elif us == 0:
            lk.interval[mid] = self.host.default_intervals(lk).get(mid, 0.0)
        else:
            lk.interval[mid] = max(us * 1e-6, 1.0 / MAX_RATE_HZ) if us > 0 else 1.0 / MAX_RATE_HZ
        lk.next_due.pop(mid, None)
        return M.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ modes, streams
    def _set_mode(self, lk: Link, msg: Any) -> None:
        if msg.target_system not in (0, self.host.sysid):
            return
        _, events = self.ap.set_mode(int(msg.custom_mode))
        self.host.act(events)

    def _request_data_stream(self, lk: Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        sid = msg.req_stream_id
        groups = DATA_STREAMS.values() if sid == M.MAV_DATA_STREAM_ALL else (
            [DATA_STREAMS[sid]] if sid in DATA_STREAMS else [])
        rate = min(float(msg.req_message_rate), MAX_RATE_HZ)
        for ids in groups:
            for mid in ids:
                lk.interval[mid] = 1.0 / rate if (msg.start_stop and rate > 0) else 0.0
                lk.next_due.pop(mid, None)

    # ------------------------------------------------------------------ parameters
    def _param_value(self, lk: Link, i: int, index: int | None = None) -> None:
        """PARAM_VALUE of parameter ``i``, saying ``index`` (default ``i``; ArduPilot echoes
        a read's index: -1, sent as 65535, for a read by name)."""
        p = self.params.at(i)
        if p is None:
            return
        self.host.send_to(lk, M.MAVLink_param_value_message(
            self.params.ids[i], float(p.value), p.ptype, len(self.params),
            i if index is None else index))

    def announce_param(self, name: str) -> None:
        """PARAM_VALUE of ``name``, index -1 (65535), to every link that sent something:
        what ArduPilot sends when it saves a parameter itself (``AP_Param::save_sync``,
        ``GCS::send_parameter_value`` to the active channels)."""
        i = self.params.index(name)
        for lk in self.host.active_peers():
            self._param_value(lk, i, 0xFFFF)

    def _param_request_list(self, lk: Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        for i in range(len(self.params)):
            self._param_value(lk, i)

    def _param_request_read(self, lk: Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.param_index >= 0:
            self._param_value(lk, msg.param_index)
            return
        name = pm.text_of(msg.param_id)
        if name in self.params:
            self._param_value(lk, self.params.index(name), 0xFFFF)

    def _param_set(self, lk: Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        host = self.host
        name = pm.text_of(msg.param_id)
        if name not in self.params:
            host.statustext(f"Param {name[:30]} unknown", M.MAV_SEVERITY_WARNING,
                            key="param-unknown")
            return
        why = self.params.set(name, float(msg.param_value))
        if why:
            host.statustext(f"Param refused: {why}", M.MAV_SEVERITY_WARNING,
                            key=f"param-{name}")
        else:
            p = self.params.get(name)
            if p is not None and p.reboot:
                host.statustext(f"{name} takes effect after restart", key="reboot")
        i = self.params.index(name)
        for other in list(host.peers()):  # ArduPilot announces a set on every link
            self._param_value(other, i)

    # ------------------------------------------------------------------ FTP, missions, time
    def _ftp(self, lk: Link, msg: Any) -> None:
        if msg.target_system not in (0, self.host.sysid):
            return
        payload = bytes(msg.payload)
        if len(payload) < 12:
            return
        seq, session, opcode = struct.unpack_from("<HBB", payload, 0)
        if opcode in (1, 2):  # TerminateSession, ResetSessions -> ACK
            reply_op, data = 128, b""
        else:
            reply_op = 129  # NAK: no files here; MAVProxy then falls back to PARAM_REQUEST_LIST
            data = bytes([10 if opcode in (3, 4, 6, 13) else 7])  # FileNotFound / UnknownCommand
        hdr = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, reply_op, len(data), opcode,
                          0, 0, 0)
        body = (hdr + data).ljust(251, b"\0")
        self.host.send_to(lk, M.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(body)))

    def _set_current(self, seq: int, announce: bool = True) -> bool:
        """Make mission item ``seq`` current (False if it does not exist); ``announce``:
        send MISSION_CURRENT to every link now."""
        ap = self.ap
        ok = ap.mission.set_current(seq, ap, ap.mode_name == "AUTO")
        if ok and announce:
            self.host.mission_current()
        return ok

    def _mission_set_current(self, lk: Link, msg: Any) -> None:
        """MISSION_SET_CURRENT: answered by MISSION_CURRENT (a bad seq: nothing, a text)."""
        if not self._set_current(int(msg.seq)):
            self.host.statustext(f"Mission item {msg.seq} does not exist",
                                 M.MAV_SEVERITY_WARNING)

    def _mission_item_int(self, lk: Link, msg: Any) -> None:
        """``current = 2``: a guided point (MISSION_ACK); an upload item otherwise."""
        if not self._for_us(msg.target_system, msg.target_component):
            return
        host = self.host
        if msg.current == 2 and msg.mission_type == M.MAV_MISSION_TYPE_MISSION:
            result, events = self.ap.guided.mission_item(msg.x * 1e-7, msg.y * 1e-7,
                                                         float(msg.z), msg.frame)
            if events:
                host.act(events)
            host.send_to(lk, M.MAVLink_mission_ack_message(
                msg.get_srcSystem(), msg.get_srcComponent(), result, msg.mission_type))
        else:
            self.transfer.item(lk, msg)

    def _timesync(self, lk: Link, msg: Any) -> None:
        if msg.tc1 == 0:
            self.host.send_to(lk, M.MAVLink_timesync_message(
                int(self.host.now_s() * 1e9), msg.ts1))

    # ------------------------------------------------------------------ guided setpoints
    def _setpoint(self, lk: Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        host = self.host
        events = self.ap.guided.setpoint(msg.lat_int * 1e-7, msg.lon_int * 1e-7,
                                         float(msg.alt), msg.coordinate_frame, msg.type_mask,
                                         host.now_s())
        if events:
            host.act(events)
