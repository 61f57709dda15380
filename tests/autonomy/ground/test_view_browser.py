"""``swarm view`` in a real browser: Debian's Chromium, driven by playwright (no download).

The page is served by :class:`ViewServer` fed from real Zenoh (a test session publishes an
agent's state and its map, as agents do); a real ``swarm vehicle`` process flies under it.
Checked: the page loads; the heatmap canvas shows the belief (its pixels change where the
map changed, and only there); a Pause click puts that vehicle in LOITER, read back over
MAVLink; a screenshot is saved.
"""

from __future__ import annotations

import asyncio
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest
from conftest import GroundStation, ZenohRecorder, free_base_port, needs, start_vehicle

from autonomy.ground.ctl import Target, command_vehicle
from autonomy.ground.listen import GroundListener
from autonomy.ground.snapshot import SnapshotBuilder
from autonomy.ground.view import ViewServer, vehicle_commander
from protocol import mavlink as pm
from protocol.keys import KeySpace
from protocol.messages import AgentState, AgentStatus, MapDigest, encode
from protocol.mission import load_scenario
from protocol.zenoh_cfg import ZenohConfig, open_session

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
pytestmark = [pytest.mark.slow, pytest.mark.timeout(180), needs("chromium")]
SC = load_scenario("small")


class ServerThread:
    """A ViewServer on its own asyncio loop in a thread, on a free port."""

    def __init__(self, server: ViewServer) -> None:
        self.server = server
        self.loop = asyncio.new_event_loop()
        self.ready = threading.Event()
        self.port = 0
        self.t = threading.Thread(target=self._main, daemon=True)

    def _main(self) -> None:
        asyncio.set_event_loop(self.loop)
        self.port = self.loop.run_until_complete(self.server.start("127.0.0.1", 0))
        self.ready.set()
        self.loop.run_forever()

    def __enter__(self) -> ServerThread:
        self.t.start()
        assert self.ready.wait(10)
        return self

    def __exit__(self, *exc: object) -> None:
        asyncio.run_coroutine_threadsafe(self.server.stop(), self.loop).result(10)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.t.join(10)


def _map(hot: tuple[slice, slice] | None) -> np.ndarray:
    """A flat map with one bright cell in the south-east corner (so both maps have the
    same maximum, the page's colour scale), and the ``hot`` block as bright."""
    a = np.full(SC.shape, 0.002, dtype=np.float32)
    a[-1, 0] = 0.05
    if hot is not None:
        a[hot] = 0.05
    return a


def _pixels(page, x0: int, y0: int, w: int, h: int) -> list[int]:  # noqa: ANN001
    return page.evaluate(
        """([x, y, w, h]) => Array.from(document.getElementById('belief').getContext('2d')
             .getImageData(x, y, w, h).data)""", [x0, y0, w, h])


def test_page_shows_the_belief_and_pause_loiters_the_vehicle(tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    base = free_base_port()
    veh = start_vehicle(base, speedup="20")
    rec = ZenohRecorder("view1")
    keys = KeySpace("view1")
    pub = open_session(ZenohConfig(connect=(rec.endpoint,), multicast_scouting=False))
    target = Target(0, 1, f"tcp:127.0.0.1:{base}")
    try:
        assert command_vehicle(target, "start", "plane", 80.0, 15.0)[-1][1] == "ACCEPTED"
        listener = GroundListener(keys, ZenohConfig(connect=(rec.endpoint,),
                                                    multicast_scouting=False))
        listener.open()
        token = pub.liveliness().declare_token(keys.alive(0))
        server = ViewServer(listener, SnapshotBuilder(SC.area_frame()),
                            vehicle_commander([target], "plane"), rate_hz=4.0)

        def publish(step: int, hot: tuple[slice, slice] | None) -> None:
            pub.put(keys.state(0), encode(AgentState(
                uav=0, step=step, sim_time_us=step * 25_000_000, lat_e7=-353_500_000,
                lon_e7=1_491_800_000, alt_m=700.0, cell=(3, 4), heading=0,
                status=AgentStatus.SEARCHING, armed=True, guided=True, flight_mode=15,
                targets_confirmed=0, decisions=step, setpoints_sent=step, msgs_sent=1,
                msgs_received=1, msgs_rejected=0, digest=bytes(16))))
            pub.put(keys.digest(0), encode(MapDigest(uav=0, step=step, digest=b"\x05" * 16,
                                                     coarse=_map(hot))))

        with ServerThread(server) as st, sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1200, "height": 800})
            publish(10, None)
            page.goto(f"http://127.0.0.1:{st.port}/")
            page.wait_for_function("window.lastSnapshot && window.lastSnapshot.belief "
                                   "&& window.lastSnapshot.belief.step === 10", timeout=20000)
            # cells ix 10..19, iy 10..19 on a 40 x 40 grid drawn 560 px (14 px a cell),
            # north up: x 140..280, y 560 - 280 .. 560 - 140 (a margin of a cell inside)
            hot_px = (154, 294, 112, 112)
            cold_px = (14, 14, 56, 56)  # the north-west corner: never hot
            before_hot, before_cold = _pixels(page, *hot_px), _pixels(page, *cold_px)
            publish(20, (slice(10, 20), slice(10, 20)))
            page.wait_for_function("window.lastSnapshot.belief.step === 20", timeout=20000)
            page.wait_for_timeout(100)  # the frame after the snapshot
            after_hot, after_cold = _pixels(page, *hot_px), _pixels(page, *cold_px)
            changed = np.mean(np.array(before_hot) != np.array(after_hot))
            assert changed > 0.5, changed  # the hot block is drawn differently ...
            assert before_cold == after_cold  # ... and where the map did not change, nothing
            assert page.locator("#agents tbody tr").count() == 1
            page.screenshot(path=str(tmp_path / "view.png"))
            # Pause (UAV 0): the vehicle goes to LOITER, as the page's ACK and MAVLink say
            page.click("#pause-0")
            page.wait_for_function("window.lastAck && window.lastAck.cmd === 'pause'",
                                   timeout=20000)
            ack = page.evaluate("window.lastAck")
            assert ack["ack"][-1]["result"] == "ACCEPTED", ack
            with GroundStation(f"tcp:127.0.0.1:{base}") as gcs:
                gcs.wait("HEARTBEAT", lambda m: m.custom_mode == pm.mode_number(
                    "LOITER", "plane"), 5)
            browser.close()
        assert server.snapshots >= 4
        token.undeclare()
        listener.close()
    finally:
        pub.close()
        rec.close()
        veh.terminate()
        veh.wait(10)
    assert (tmp_path / "view.png").stat().st_size > 10_000
