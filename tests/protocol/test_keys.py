"""Key expressions: build/parse round trip, wildcards, foreign keys rejected."""

from __future__ import annotations

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.errors import KeyExprError
from protocol.keys import (
    HIST_MAX_STEPS,
    PER_UAV,
    UAV_ID_MAX,
    KeySpace,
    Kind,
    ParsedKey,
    check_mission,
    check_uav,
    hist_parameters,
    hist_params,
)

KS = KeySpace("m1")


def test_layout():
    assert KS.prefix == "swarm/m1"
    assert KS.detect(0) == "swarm/m1/detect/0"
    assert KS.readings(1) == "swarm/m1/readings/1"
    assert KS.obs(2) == "swarm/m1/obs/2"
    assert KS.plan(3) == "swarm/m1/plan/3"
    assert KS.state(4) == "swarm/m1/state/4"
    assert KS.digest(5) == "swarm/m1/digest/5"
    assert KS.alive(6) == "swarm/m1/alive/6"
    assert KS.truth(7) == "swarm/m1/truth/7"
    assert KS.clock() == "swarm/m1/clock"
    assert KS.clock_hold(8) == "swarm/m1/clock/hold/8"
    assert KS.wildcard(Kind.OBS) == "swarm/m1/obs/*"
    assert KS.wildcard(Kind.CLOCK_HOLD) == "swarm/m1/clock/hold/*"
    assert KS.everything() == "swarm/m1/**"
    assert KeySpace().prefix == "swarm/default"
    assert KeySpace("x", root="org/fleet-2").obs(1) == "org/fleet-2/x/obs/1"


@pytest.mark.parametrize("kind", list(Kind))
@pytest.mark.parametrize("uav", [0, 1, 42, UAV_ID_MAX])
def test_round_trip_and_valid_zenoh_keys(kind, uav):
    u = None if kind not in PER_UAV else uav
    key = KS.key(kind, u)
    assert KS.parse(key) == ParsedKey(kind, u)
    assert KS.parse(zenoh.KeyExpr(key)) == ParsedKey(kind, u)
    assert str(zenoh.KeyExpr(key)) == key  # already canonical
    wild = zenoh.KeyExpr(KS.wildcard(kind))
    assert wild.intersects(zenoh.KeyExpr(key))
    assert zenoh.KeyExpr(KS.everything()).intersects(zenoh.KeyExpr(key))


def test_wildcards_do_not_cross_kinds_or_missions():
    other = KeySpace("m2")
    for kind in Kind:
        w = zenoh.KeyExpr(KS.wildcard(kind))
        for k2 in Kind:
            key = zenoh.KeyExpr(KS.key(k2, None if k2 not in PER_UAV else 1))
            assert w.intersects(key) == (k2 is kind)
        key = zenoh.KeyExpr(other.key(kind, None if kind not in PER_UAV else 1))
        assert not w.intersects(key)


@pytest.mark.parametrize(
    "key",
    [
        "swarm/m2/obs/1",
        "swarm/m1x/obs/1",
        "other/m1/obs/1",
        "swarm/m1/obs",
        "swarm/m1/obs/",
        "swarm/m1/obs/01",
        "swarm/m1/obs/-1",
        "swarm/m1/obs/+1",
        "swarm/m1/obs/ 1",
        "swarm/m1/obs/65536",
        "swarm/m1/obs/999999",
        "swarm/m1/obs/*",
        "swarm/m1/obs/1/extra",
        "swarm/m1/unknown/1",
        "swarm/m1/sensor/1",  # a retired key
        "swarm/m1/clock/1",
        "swarm/m1/clock/hold",
        "swarm/m1/clock/hold/x",
        "swarm/m1/hold/1",
        "swarm/m1/clock/",
        "swarm/m1",
        "swarm/m1/",
        "",
        "swarm/m1/**",
    ],
)
def test_foreign_keys_rejected(key):
    with pytest.raises(KeyExprError):
        KS.parse(key)


@pytest.mark.parametrize(
    "name", ["", "a/b", "*", "**", "$x", "m?", "m#", "-lead", "a b", "x" * 65, 5, None]
)
def test_invalid_mission_names(name):
    with pytest.raises(KeyExprError):
        check_mission(name)
    with pytest.raises(KeyExprError):
        KeySpace(name)  # type: ignore[arg-type]


@pytest.mark.parametrize("root", ["", "a//b", "/a", "a/*", "a/$*"])
def test_invalid_roots(root):
    with pytest.raises(KeyExprError):
        KeySpace("m", root=root)


@pytest.mark.parametrize("uav", [-1, UAV_ID_MAX + 1, 1.0, "1", True, None])
def test_invalid_uav_ids(uav):
    with pytest.raises(KeyExprError):
        check_uav(uav)
    with pytest.raises(KeyExprError):
        KS.obs(uav)  # type: ignore[arg-type]


def test_clock_key_takes_no_uav():
    with pytest.raises(KeyExprError):
        KS.key(Kind.CLOCK, 1)
    with pytest.raises(KeyExprError):
        KS.key(Kind.OBS, None)


def test_per_uav_kinds():
    assert Kind.CLOCK not in PER_UAV and Kind.SIM_TARGETS not in PER_UAV
    assert len(PER_UAV) == len(Kind) - 2


@settings(max_examples=200, deadline=None)
@given(
    st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,20}", fullmatch=True),
    st.sampled_from(sorted(PER_UAV)),
    st.integers(0, UAV_ID_MAX),
)
def test_property_round_trip(mission, kind, uav):
    ks = KeySpace(mission)
    assert ks.parse(ks.key(kind, uav)) == ParsedKey(kind, uav)
    # another mission never accepts it
    with pytest.raises(KeyExprError):
        KeySpace(mission + "x").parse(ks.key(kind, uav))


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=40))
def test_property_parse_never_crashes(text):
    try:
        KS.parse(text)
    except KeyExprError:
        pass
    try:
        KS.parse("swarm/m1/" + text)
    except KeyExprError:
        pass


def test_history_key_and_query_parameters() -> None:
    ks = KeySpace("m1")
    assert ks.hist(3) == "swarm/m1/hist/3"
    assert ks.parse("swarm/m1/hist/3") == ParsedKey(Kind.HIST, 3)
    assert hist_params(hist_parameters(5, 90)) == (5, 90)
    for bad in ("", "from=1", "from=1;to=x", "from=-1;to=3", "from=9;to=3", "to=1;to=2",
                "from=1;to=2;x=3", f"from=0;to={HIST_MAX_STEPS + 1}", "from=1e3;to=5"):
        with pytest.raises(KeyExprError):
            hist_params(bad)
