"""The swarm's Zenoh access-control list and TLS config, as built (no network here; the
secure SITL run checks them against a real router)."""

from __future__ import annotations

from protocol.keys import KeySpace, Kind
from protocol.zenoh_security import (
    access_control,
    client_config,
    common_name,
    router_config,
    tls_link,
)


def _granted(acl: dict, subject: str) -> dict[str, set[str]]:
    rules = {r["id"]: r for r in acl["rules"]}
    out: dict[str, set[str]] = {}
    for p in acl["policies"]:
        if subject in p["subjects"]:
            for rid in p["rules"]:
                r = rules[rid]
                for m in r["messages"]:
                    if "ingress" in r["flows"]:
                        out.setdefault(m, set()).update(r["key_exprs"])
    return out


def test_only_agent_k_publishes_its_keys_and_only_the_world_the_readings() -> None:
    ks = KeySpace("m")
    acl = access_control(ks, 3)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert {s["id"]: s["cert_common_names"] for s in acl["subjects"]}["agent1"] == ["agent1"]
    a1 = _granted(acl, "agent1")
    assert ks.obs(1) in a1["put"] and ks.plan(1) in a1["put"] and ks.state(1) in a1["put"]
    assert not {ks.obs(0), ks.obs(2), ks.truth(1), ks.clock()} & a1["put"]
    assert a1["liveliness_token"] == {ks.alive(1)} and a1["declare_queryable"] == {ks.hist(1)}
    world = _granted(acl, "world")
    assert ks.clock() in world["put"] and ks.detect(0) not in world["put"]
    assert ks.wildcard(Kind.DETECT) in world["put"]
    assert all("/sensor/" not in k for r in acl["rules"] for k in r["key_exprs"])
    assert all(not k.startswith(ks.prefix + "/obs") for k in world["put"])
    view = _granted(acl, "view")
    assert "put" not in view and "liveliness_token" not in view  # a viewer reads only
    for who in ("view", "agent1", "vehicle2", "world"):
        assert ks.everything() in _granted(acl, who)["declare_subscriber"]
    assert common_name("vehicle", 2) == "vehicle2"


def test_router_and_client_configs_are_mutual_tls() -> None:
    tls = {"root_ca_certificate": "ca.pem", "listen_certificate": "r.pem",
           "listen_private_key": "r.key", "enable_mtls": True}
    r = router_config("tls/127.0.0.1:7447", tls, {"enabled": True})
    assert r["mode"] == "router" and r["listen"]["endpoints"] == ["tls/127.0.0.1:7447"]
    assert r["transport"]["link"]["tls"]["enable_mtls"] is True
    c = client_config("tls/localhost:7447", tls)
    assert c["mode"] == "client" and c["connect"]["endpoints"] == ["tls/localhost:7447"]


def test_meshed_routers_relay_everything_and_members_stay_bounded() -> None:
    """With routers to mesh with, they (by their certificates' names) relay every message of
    the namespace; the members' grants are unchanged; a meshing router's TLS holds both its
    listening and its connecting certificate, and it connects on and bounds its links."""
    ks = KeySpace("m")
    plain, meshed = access_control(ks, 3), access_control(ks, 3, ("router0", "router1"))
    subj = {s["id"]: s["cert_common_names"] for s in meshed["subjects"]}
    assert subj["routers"] == ["router0", "router1"] and "routers" not in {
        s["id"] for s in plain["subjects"]}
    relay = _granted(meshed, "routers")
    assert all(relay[m] == {ks.everything()} for m in ("put", "declare_queryable", "reply",
                                                       "liveliness_token", "query"))
    assert _granted(meshed, "agent1") == _granted(plain, "agent1")
    assert common_name("router", 2) == "router2" and common_name("router") == "router"
    tls = tls_link("ca.pem", "r.pem", "r.key", listen=True, connect=True)
    assert tls["listen_certificate"] == tls["connect_certificate"] == "r.pem"
    assert tls["enable_mtls"] and tls["root_ca_certificate"] == "ca.pem"
    assert "listen_certificate" not in tls_link("ca", "c", "k", listen=False)
    cfg = router_config(["tls/127.0.0.1:7447", "tls/10.213.0.2:7447"], tls, meshed,
                        connect=["tls/10.213.0.1:7000"], lease_ms=3000)
    assert cfg["listen"]["endpoints"] == ["tls/127.0.0.1:7447", "tls/10.213.0.2:7447"]
    assert cfg["connect"]["endpoints"] == ["tls/10.213.0.1:7000"]
    assert cfg["transport"]["link"]["tx"]["lease"] == 3000
