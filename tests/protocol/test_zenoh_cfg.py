"""Zenoh set-up: config building, and real sessions on loopback."""

from __future__ import annotations

import queue
import time

import numpy as np
import pytest
import zenoh

from protocol.config import ConfigError, load
from protocol.errors import MessageError, ZenohSetupError
from protocol.keys import KeySpace, Kind
from protocol.messages import CimDelta, decode, encode
from protocol.zenoh_cfg import (
    ZenohConfig,
    build_config,
    free_tcp_port,
    loopback_endpoint,
    open_session,
    zenoh_version,
)

pytestmark = pytest.mark.timeout(60)


def _json(zc: zenoh.Config, path: str) -> str:
    return zc.get_json(path)


def test_build_config_sets_what_is_given():
    zc = build_config(
        ZenohConfig(
            mode="client",
            connect=("tcp/10.0.0.1:7447",),
            multicast_scouting=False,
            lease_ms=1000,
        )
    )
    assert _json(zc, "mode") == '"client"'
    assert _json(zc, "connect/endpoints") == '["tcp/10.0.0.1:7447"]'
    assert _json(zc, "scouting/delay") == "0"  # explicit endpoints: no 0.5 s open delay
    assert _json(zc, "scouting/multicast/enabled") == "false"
    assert _json(zc, "transport/link/tx/lease") == "1000"
    assert _json(zc, "connect/exit_on_failure") == "null"


def test_defaults_leave_zenoh_defaults():
    zc = build_config(ZenohConfig())
    assert _json(zc, "mode") == _json(zenoh.Config(), "mode")
    assert _json(zc, "scouting/delay") == "null"
    assert _json(zc, "scouting/multicast/enabled") == "null"


def test_require_connect_always_sets_a_timeout():
    zc = build_config(
        ZenohConfig(connect=("tcp/127.0.0.1:1",), require_connect=True, connect_timeout_ms=300)
    )
    assert _json(zc, "connect/exit_on_failure") == "true"
    assert _json(zc, "connect/timeout_ms") == "300"


def test_config_file_is_the_base_and_fields_override(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text(
        "{ // zenoh's own format\n mode: 'peer', listen: { endpoints: ['tcp/127.0.0.1:0'] },\n"
        " scouting: { multicast: { enabled: false } },\n"
        " transport: { link: { tx: { lease: 2000 } } } }\n"
    )
    zc = build_config(ZenohConfig(config_file=str(f)))
    assert _json(zc, "transport/link/tx/lease") == "2000"
    assert _json(zc, "listen/endpoints") == '["tcp/127.0.0.1:0"]'
    zc = build_config(ZenohConfig(config_file=str(f), lease_ms=500, mode="router"))
    assert _json(zc, "transport/link/tx/lease") == "500"
    assert _json(zc, "mode") == '"router"'
    assert _json(zc, "scouting/multicast/enabled") == "false"


def test_bad_config_file(tmp_path):
    with pytest.raises(ZenohSetupError, match="does not exist"):
        build_config(ZenohConfig(config_file=str(tmp_path / "missing.json5")))
    f = tmp_path / "bad.json5"
    f.write_text("{ mode: ")
    with pytest.raises(ZenohSetupError):
        build_config(ZenohConfig(config_file=str(f)))


def test_load_from_toml_and_overrides(tmp_path):
    t = tmp_path / "c.toml"
    t.write_text('[zenoh]\nmode = "peer"\nlisten = ["tcp/127.0.0.1:7447"]\nlease_ms = 1000\n')
    c = load(ZenohConfig, t, {"multicast_scouting": "off"}, section="zenoh")
    assert c == ZenohConfig(
        mode="peer", listen=("tcp/127.0.0.1:7447",), lease_ms=1000, multicast_scouting=False
    )
    c = load(ZenohConfig, None, {"connect": "tcp/a:1,tcp/b:2"})
    assert c.connect == ("tcp/a:1", "tcp/b:2")


@pytest.mark.parametrize(
    "over,field",
    [
        ({"mode": "master"}, "mode"),
        ({"lease_ms": "5"}, "lease_ms"),
        ({"connect_timeout_ms": "0"}, "connect_timeout_ms"),
        ({"listen": "127.0.0.1:7447"}, "endpoint"),
        ({"require_connect": "true"}, "require_connect"),
        ({"bogus": "1"}, "bogus"),
    ],
)
def test_bad_values_name_the_field(over, field):
    with pytest.raises(ConfigError, match=field):
        load(ZenohConfig, None, over)


def test_bad_values_rejected_by_build_config():
    with pytest.raises(ZenohSetupError):
        build_config(ZenohConfig(listen=("nonsense",)))


def test_open_failures_are_clear_and_bounded():
    dead = loopback_endpoint(free_tcp_port())
    t0 = time.monotonic()
    with pytest.raises(ZenohSetupError, match="cannot open"):
        open_session(
            ZenohConfig(
                connect=(dead,),
                multicast_scouting=False,
                require_connect=True,
                connect_timeout_ms=300,
            )
        )
    assert time.monotonic() - t0 < 10
    with pytest.raises(ZenohSetupError):
        open_session(ZenohConfig(listen=("tcp/127.0.0.1:99999",), multicast_scouting=False))


def test_helpers():
    assert zenoh_version().count(".") >= 2
    assert loopback_endpoint(7447) == "tcp/127.0.0.1:7447"
    with pytest.raises(ZenohSetupError):
        loopback_endpoint(0)
    assert 0 < free_tcp_port() < 65536


@pytest.fixture
def pair():
    """Two sessions on loopback: one listens, the other connects. Both always closed."""
    port = free_tcp_port()
    ep = loopback_endpoint(port)
    a = open_session(ZenohConfig(mode="peer", listen=(ep,), multicast_scouting=False))
    try:
        b = open_session(
            ZenohConfig(
                mode="peer",
                connect=(ep,),
                multicast_scouting=False,
                require_connect=True,
                connect_timeout_ms=5000,
                lease_ms=1000,
            )
        )
    except BaseException:
        a.close()
        raise
    try:
        yield a, b
    finally:
        b.close()
        a.close()


def test_pub_sub_of_an_encoded_message(pair):
    a, b = pair
    ks = KeySpace("ztest")
    got: queue.Queue = queue.Queue()
    rejected: queue.Queue = queue.Queue()

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            got.put((ks.parse(sample.key_expr), decode(sample.payload, area_shape=(10, 10))))
        except MessageError as exc:
            rejected.put(exc)

    msg = CimDelta(1, 4, 100_000_000, [3, 4], [[2, 3], [2, 4]], np.array([True, False]))
    sub = b.declare_subscriber(ks.wildcard(Kind.OBS), on_sample)
    try:
        pub = a.declare_publisher(ks.obs(1))
        # Zenoh gives no "subscriber is matched" event across sessions that we can wait on
        # cheaply, so publish until the first sample arrives (bounded by the timeout).
        deadline = time.monotonic() + 10
        item = None
        while item is None and time.monotonic() < deadline:
            pub.put(encode(msg))
            try:
                item = got.get(timeout=0.1)
            except queue.Empty:
                pass
        assert item is not None, "no sample within 10 s"
        parsed, back = item
        assert parsed.kind is Kind.OBS and parsed.uav == 1
        assert back == msg
        # a corrupt payload is rejected by decode, and the subscriber keeps working
        pub.put(b"SW garbage")
        assert isinstance(rejected.get(timeout=5), MessageError)
        pub.put(encode(msg))
        assert got.get(timeout=5)[1] == msg
        pub.undeclare()
    finally:
        sub.undeclare()


def test_liveliness_token_seen_then_lost_on_close():
    ks = KeySpace("ztest")
    ep = loopback_endpoint(free_tcp_port())
    watcher = open_session(ZenohConfig(listen=(ep,), multicast_scouting=False))
    events: queue.Queue = queue.Queue()
    try:
        sub = watcher.liveliness().declare_subscriber(
            ks.wildcard(Kind.ALIVE),
            lambda s: events.put((s.kind, ks.parse(s.key_expr).uav)),
            history=True,
        )
        agent = open_session(
            ZenohConfig(
                connect=(ep,),
                multicast_scouting=False,
                require_connect=True,
                connect_timeout_ms=5000,
            )
        )
        try:
            agent.liveliness().declare_token(ks.alive(3))
            assert events.get(timeout=10) == (zenoh.SampleKind.PUT, 3)
        finally:
            agent.close()  # the token goes with the session
        assert events.get(timeout=10) == (zenoh.SampleKind.DELETE, 3)
        sub.undeclare()
    finally:
        watcher.close()
