"""The ground tools on real sockets: ``swarm ctl`` against a ``swarm vehicle`` process,
``swarm status`` against real Zenoh messages, and the picture behind both."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from conftest import GroundStation, ZenohRecorder, free_base_port, start_vehicle

from autonomy.cli import main
from autonomy.ground.picture import SwarmPicture
from protocol import mavlink as pm
from protocol.keys import Kind
from protocol.messages import AgentState, AgentStatus, MapDigest, encode
from protocol.zenoh_cfg import ZenohConfig, open_session

pytestmark = pytest.mark.timeout(120)


def _state(uav: int, step: int, digest: bytes = bytes(16), **kw: object) -> AgentState:
    base = dict(uav=uav, step=step, sim_time_us=step * 25_000_000, lat_e7=-353_600_000,
                lon_e7=1_491_700_000, alt_m=700.0, cell=(uav, 3), heading=0,
                status=AgentStatus.SEARCHING, armed=True, guided=True, flight_mode=15,
                targets_confirmed=2, decisions=step, setpoints_sent=step, msgs_sent=10,
                msgs_received=20, msgs_rejected=1, digest=digest)
    base.update(kw)
    return AgentState(**base)  # type: ignore[arg-type]


def test_the_picture_says_who_agrees() -> None:
    p = SwarmPicture()
    for u in range(3):
        p.on_alive(u, True)
        p.on_message(Kind.STATE, u, _state(u, 30), 1.0)
        d = b"\x01" * 16 if u < 2 else b"\x02" * 16
        p.on_message(Kind.DIGEST, u, MapDigest(uav=u, step=20, digest=d), 1.0)
    assert p.agreement() == (20, False)
    rows = p.rows("plane")
    assert [r["agrees"] for r in rows] == [True, True, False]
    assert rows[0]["mode"] == "GUIDED" and rows[0]["peers"] == 2
    p.on_message(Kind.DIGEST, 2, MapDigest(uav=2, step=30, digest=b"\x03" * 16), 2.0)
    assert p.agreement() == (20, False)  # 30 is not common yet
    p.on_alive(1, False)
    assert p.rows()[0]["peers"] == 1


def test_status_once_prints_the_table_from_zenoh(capsys) -> None:  # noqa: ANN001
    rec = ZenohRecorder("gt1")
    try:
        pub = open_session(ZenohConfig(connect=(rec.endpoint,), multicast_scouting=False))
        try:
            toks = [pub.liveliness().declare_token(rec.keys.alive(u)) for u in range(2)]
            stop = threading.Event()

            def feed() -> None:
                k = 0
                while not stop.wait(0.1):
                    k += 1
                    for u in range(2):
                        pub.put(rec.keys.state(u), encode(_state(u, 40 + k)))
                        pub.put(rec.keys.digest(u), encode(MapDigest(
                            uav=u, step=40, digest=b"\x07" * 16,
                            coarse=np.full((4, 4), 0.01, dtype=np.float32))))

            th = threading.Thread(target=feed, daemon=True)
            th.start()
            rc = main(["status", "--once", "--listen-s", "2", "--mission", "gt1",
                       "--zenoh-connect", rec.endpoint, "--no-zenoh-multicast"])
            stop.set()
            th.join(2)
            for t in toks:
                t.undeclare()
        finally:
            pub.close()
    finally:
        rec.close()
    out = capsys.readouterr().out
    assert rc == 0
    assert "map digests at step 40 agree" in out, out
    assert "SEARCHING" in out and "GUIDED" in out and "10/20/1" in out


@pytest.mark.slow
def test_ctl_sends_what_a_gcs_would_and_reports_each_ack(capsys) -> None:  # noqa: ANN001
    base = free_base_port()
    v = start_vehicle(base, speedup="50")
    try:
        args = ["ctl", "--uavs", "1", "--base-port", str(base), "--timeout-s", "15"]
        # the GPS warms up first: start retries until the arming is accepted
        assert main([*args[:1], "start", *args[1:], "--alt-m", "60"]) == 0
        out = capsys.readouterr().out
        assert "arm -> ACCEPTED" in out and "mode GUIDED -> ACCEPTED" in out
        assert "takeoff -> ACCEPTED" in out
        with GroundStation(f"tcp:127.0.0.1:{base}") as gcs:
            gcs.wait("HEARTBEAT", lambda m: m.custom_mode == pm.mode_number("GUIDED", "plane")
                     and m.base_mode & pm.mav.MAV_MODE_FLAG_SAFETY_ARMED)
            for action, mode in (("pause", "LOITER"), ("resume", "GUIDED"), ("rtl", "RTL")):
                assert main([args[0], action, *args[1:]]) == 0
                assert f"mode {mode} -> ACCEPTED" in capsys.readouterr().out
                gcs.wait("HEARTBEAT", lambda m, md=mode: m.custom_mode == pm.mode_number(
                    md, "plane"), 5)
        # a vehicle that is not there: said, exit 1
        assert main(["ctl", "pause", "--connect", f"tcp:127.0.0.1:{free_base_port()}",
                     "--sysid", "9", "--timeout-s", "1"]) == 1
        out = capsys.readouterr().out
        assert "NO HEARTBEAT" in out or "FAILED" in out, out
        assert main(["ctl", "pause", "--uav", "5", "--uavs", "3"]) == 2
        assert main(["ctl", "pause", "--signing-key", "/nonexistent/signing.key"]) == 2
        assert "cannot read signing key file /nonexistent/signing.key" in \
            capsys.readouterr().out
    finally:
        v.terminate()
        v.wait(10)


def test_the_view_refuses_malformed_page_requests_and_keeps_serving() -> None:
    import asyncio
    import json as _json

    import aiohttp

    from autonomy.ground.snapshot import SnapshotBuilder
    from autonomy.ground.view import ViewServer
    from protocol.mission import load_scenario

    calls: list[tuple[str, int | None]] = []
    server = ViewServer(None, SnapshotBuilder(load_scenario("small").area_frame()),
                        lambda cmd, uav: calls.append((cmd, uav)) or [], rate_hz=10.0)

    async def go() -> list[dict]:
        port = await server.start("127.0.0.1", 0)
        out = []
        try:
            async with aiohttp.ClientSession() as http:
                async with http.ws_connect(f"http://127.0.0.1:{port}/ws") as ws:
                    first = _json.loads((await ws.receive()).data)  # the snapshot
                    assert first["grid"] == [40, 40]
                    for bad in ("not json", '{"cmd": "explode"}', '{"cmd": "pause", "uav": "x"}',
                                '{"cmd": "pause", "uav": true}', '{"uav": 1}', "[1, 2]"):
                        await ws.send_str(bad)
                        while True:
                            m = _json.loads((await ws.receive()).data)
                            if "ack" in m:
                                out.append(m)
                                break
                    await ws.send_bytes(b"\x00\x01")  # binary: ignored
                async with http.get(f"http://127.0.0.1:{port}/snapshot.json") as r:
                    assert (await r.json())["grid"] == [40, 40]
        finally:
            await server.stop()
        return out

    replies = asyncio.run(go())
    assert len(replies) == 6 and all(r["error"] and r["ack"] == [] for r in replies)
    assert calls == [] and server.refused == 6


def test_the_view_keeps_drawing_tracks_past_the_pictures_track_length() -> None:
    from autonomy.ground.snapshot import SnapshotBuilder
    from protocol.mission import load_scenario

    p = SwarmPicture()
    b = SnapshotBuilder(load_scenario("small").area_frame())
    for k in range(4100):  # more positions than the picture keeps (4000)
        p.on_message(Kind.STATE, 0, _state(0, k, lat_e7=-353_600_000 + k), 1.0)
        if k % 1000 == 0 or k == 4099:
            snap = b.build(p)
    tr = snap["uavs"][0]["track"]
    assert len(tr) == 4000 and tr[-1] == snap["uavs"][0]["pos"]
    last_y = b.xy(-35.36 + 4099e-7, 149.17)[1][0]
    assert abs(tr[-1][1] - round(float(last_y), 2)) < 1e-9


def test_the_views_commander_says_a_vehicle_it_cannot_reach_and_goes_on() -> None:
    """A bad ``--vehicle`` URL is reported as that vehicle's FAILED command, not raised; the
    other vehicles are still commanded."""
    from autonomy.ground.ctl import Target
    from autonomy.ground.view import vehicle_commander

    acks = vehicle_commander([Target(0, 1, "nonsense-url"), Target(1, 2, "also-bad")],
                             "plane", timeout_s=1.0)("pause", None)
    assert [a["uav"] for a in acks] == [0, 1]
    assert all(a["what"] == "connect" and a["result"].startswith("FAILED (unknown MAVLink")
               for a in acks)
