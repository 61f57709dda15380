"""The scripted ground station against a peer that sends garbage, heartbeats, or nothing."""

from __future__ import annotations

import random
import socket
import threading
from collections.abc import Iterator

import pytest

from protocol import mavlink as pm
from protocol.mavlink.gcs import GroundStation, GroundStationTimeout


@pytest.fixture
def peer() -> Iterator[tuple[int, list[bytes]]]:
    """A TCP peer that sends the byte strings queued in its list once a client connects."""
    ls = socket.socket()
    ls.bind(("127.0.0.1", 0))
    ls.listen(1)
    out: list[bytes] = []
    stop = threading.Event()

    def serve() -> None:
        conn, _ = ls.accept()
        with conn:
            while not stop.is_set():
                while out:
                    conn.sendall(out.pop(0))
                stop.wait(0.01)

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    yield ls.getsockname()[1], out
    stop.set()
    t.join(2)
    ls.close()


@pytest.mark.parametrize("seed", [7, 10, 11, 12])
def test_garbage_is_counted_and_the_heartbeat_behind_it_is_read(peer, seed: int) -> None:
    """Garbage, then the vehicle's 1 Hz heartbeats: a start marker in the garbage can claim
    up to 263 bytes and hold the parser until they came (MAVLink framing, the C parser's
    too), so the heartbeat is read at the latest once the next ones flush that claim.
    Seeds 7, 10 and 11 hold a claim over the first heartbeat."""
    port, out = peer
    vehicle = pm.MavLink(1, 1)
    hb = [vehicle.encode(pm.mavlink2.MAVLink_heartbeat_message(
        pm.mavlink2.MAV_TYPE_FIXED_WING, pm.mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 15, 4, 3))
        for _ in range(14)]  # 14 x 21 bytes outlast any claim
    with GroundStation(f"tcp:127.0.0.1:{port}") as gcs:
        out.append(random.Random(seed).randbytes(300) + b"\xfd" * 20 + b"".join(hb))
        assert gcs.wait_until(lambda: gcs.hb is not None, 5.0)
        assert gcs.hb.custom_mode == 15 and gcs.link.rx_errors > 0


def test_silence_is_a_bounded_timeout(peer) -> None:
    port, _ = peer
    with GroundStation(f"tcp:127.0.0.1:{port}") as gcs:
        with pytest.raises(GroundStationTimeout, match="COMMAND_ACK"):
            gcs.command(pm.mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=0.3)
        assert not gcs.command_accepted(pm.mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1,
                                        timeout_s=0.6)
        with pytest.raises(GroundStationTimeout, match="HEARTBEAT"):
            gcs.launch(timeout_s=0.3)
