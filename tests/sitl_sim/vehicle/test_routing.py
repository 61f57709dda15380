"""MAVLink routing between the vehicle's links: ArduPilot's rules (``MAVLink_routing.cpp``),
pure, then over real sockets (a ground station on SERIAL0 and a companion on SERIAL1)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest
from conftest import GroundStation
from vehicle_helpers import make_vehicle

from protocol import mavlink as pm
from protocol.mavlink import mavlink2 as M
from protocol.mavlink.statustext import TextAssembler, statustext_chunks
from sitl_sim.vehicle.routing import Router
from sitl_sim.vehicle.server import Vehicle


@pytest.fixture
def vehicle() -> Iterator[Vehicle]:
    v, _ = make_vehicle()
    yield v
    v.stop()
    assert v.error is None


class _Link:
    def __init__(self, name: str) -> None:
        self.name = name

    def __repr__(self) -> str:
        return self.name


def _from(sysid: int, compid: int, msg: Any) -> Any:
    """``msg`` as if received from ``(sysid, compid)``."""
    buf = pm.MavLink(sysid, compid).encode(msg)
    return pm.MavLink(255, 250).feed(buf)[0]


def _hb() -> Any:
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)


def test_routing_rules_pure() -> None:
    gcs, comp, udp = _Link("gcs"), _Link("companion"), _Link("udp")
    links = [gcs, comp, udp]
    r = Router(1, 1)
    # a HEARTBEAT goes to every other link that sent something (ArduPilot's active links),
    # learned or not; it is also handled
    assert r.route(comp, _from(1, 191, _hb()), links) == ([], True)
    assert r.is_active(comp) and not r.is_active(gcs) and not r.is_active(udp)
    # a broadcast (STATUSTEXT has no target) goes only where a route was learned
    text = M.MAVLink_statustext_message(6, b"agent0: searching", 0, 0)
    assert r.route(comp, _from(1, 191, text), links) == ([], True)
    r.route(gcs, _from(255, 190, _hb()), links)  # the GCS is learned on its link
    assert r.route(comp, _from(1, 191, text), links) == ([gcs], True)
    assert r.route(comp, _from(1, 191, _hb()), links) == ([gcs], True)  # gcs is active now
    # a command for the companion computer is forwarded to it only, not handled here
    cmd = M.MAVLink_command_long_message(1, 191, 31000, 0, 0, 0, 0, 0, 0, 0, 0)
    assert r.route(gcs, _from(255, 190, cmd), links) == ([comp], False)
    # a command for the autopilot is handled, not forwarded
    arm = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0,
                                         0, 0, 0, 0)
    assert r.route(gcs, _from(255, 190, arm), links) == ([], True)
    # the companion's ACK to the GCS goes back to the GCS's link
    ack = M.MAVLink_command_ack_message(31000, 3, 0, 0, 255, 190)
    assert r.route(comp, _from(1, 191, ack), links) == ([gcs], False)
    # never back where it came from; our own id looped back is dropped
    assert r.route(gcs, _from(255, 190, text), links)[0] == [comp]
    assert r.route(gcs, _from(1, 1, _hb()), links) == ([], False)
    # RADIO_STATUS is never forwarded; a link that went away loses its routes
    radio = M.MAVLink_radio_status_message(0, 0, 0, 0, 0, 0, 0)
    assert r.route(comp, _from(1, 191, radio), links) == ([], True)
    assert r.route(comp, _from(1, 191, ack), [comp, udp]) == ([], False)
    assert all(x[2] is not gcs for x in r.routes)
    # a link becomes active with its first message (not RADIO_STATUS)
    r.route(udp, _from(254, 190, radio), [comp, udp])
    assert r.route(comp, _from(1, 191, _hb()), [comp, udp]) == ([], True)
    req = M.MAVLink_request_data_stream_message(1, 1, 0, 0, 0)
    r.route(udp, _from(254, 190, req), [comp, udp])
    assert r.route(comp, _from(1, 191, _hb()), [comp, udp]) == ([udp], True)


def test_companion_and_ground_station_hear_each_other_through_the_vehicle(
        vehicle: Vehicle) -> None:
    """Over real sockets: the companion's HEARTBEAT and STATUSTEXT reach a GCS on SERIAL0,
    and the GCS's command for the companion (component 191) reaches the companion, whose ACK
    comes back."""
    gcs = GroundStation(f"tcp:127.0.0.1:{vehicle.ports['serial0']}")
    comp = GroundStation(f"tcp:127.0.0.1:{vehicle.ports['serial1']}", sysid=1,
                         compid=pm.COMPANION_COMPONENT, name="companion")
    try:
        gcs.send(_hb())
        gcs.wait("HEARTBEAT")
        comp.send(pm.companion_heartbeat())
        hb = gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == pm.COMPANION_COMPONENT)
        assert hb.type == M.MAV_TYPE_ONBOARD_CONTROLLER
        comp.send(M.MAVLink_statustext_message(5, b"agent0: paused", 0, 0))
        assert gcs.text("agent0: paused") == "agent0: paused"
        gcs.send(M.MAVLink_command_long_message(1, pm.COMPANION_COMPONENT, 31000, 0, 1, 0, 0,
                                                0, 0, 0, 0))
        got = comp.wait("COMMAND_LONG", lambda m: m.command == 31000)
        assert got.get_srcSystem() == 255 and vehicle.services.commands_handled == 0
        comp.send(M.MAVLink_command_ack_message(31000, M.MAV_RESULT_UNSUPPORTED, 0, 0, 255,
                                                190))
        ack = gcs.wait("COMMAND_ACK", lambda m: m.command == 31000)
        assert ack.result == M.MAV_RESULT_UNSUPPORTED
        assert ack.get_srcComponent() == pm.COMPANION_COMPONENT
    finally:
        gcs.close()
        comp.close()


def test_long_texts_cross_the_vehicle_in_chunks_and_come_back_whole(vehicle: Vehicle) -> None:
    """A companion's 130-character STATUSTEXT goes out in MAVLink 2 chunks (id, chunk_seq),
    the vehicle forwards each to the GCS on SERIAL0, and the GCS puts the text back together;
    the vehicle's own texts go out the same way."""
    gcs = GroundStation(f"tcp:127.0.0.1:{vehicle.ports['serial0']}")
    comp = GroundStation(f"tcp:127.0.0.1:{vehicle.ports['serial1']}", sysid=1,
                         compid=pm.COMPANION_COMPONENT, name="companion")
    asm = TextAssembler(time.monotonic)
    long_text = ("agent0: preflight: AIRSPEED_MAX is 22 m/s; the diagonal legs need >= 56.6 "
                 "and AIRSPEED_MIN is 25 m/s; the straight legs need <= 18.0")
    try:
        gcs.send(_hb())
        gcs.wait("HEARTBEAT")
        comp.send(pm.companion_heartbeat())
        gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == pm.COMPANION_COMPONENT)
        chunks = statustext_chunks(M.MAV_SEVERITY_ERROR, long_text, 7)
        assert len(chunks) == 3 and {c.id for c in chunks} == {7}
        for c in chunks:
            comp.send(c)
        whole = None
        deadline = time.monotonic() + 5.0
        while whole is None and time.monotonic() < deadline:
            for m in gcs.pump(0.05):
                if m.get_type() == "STATUSTEXT" and m.get_srcComponent() == 191:
                    whole = asm.feed(m) or whole
        assert whole == (M.MAV_SEVERITY_ERROR, long_text)
        # the vehicle's own texts go the same way (this one fits: id 0, one message)
        far = pm.do_reposition(1, pm.AUTOPILOT_COMPONENT, 10.0, 10.0, 100.0, change_mode=True)
        assert gcs.command_int(far) != M.MAV_RESULT_ACCEPTED
        assert "refused" in gcs.text("refused")
    finally:
        gcs.close()
        comp.close()
