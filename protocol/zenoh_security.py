"""Zenoh security of a swarm: mutual TLS and the access-control list, as zenoh JSON5 config.

Pure: builds the JSON-able config values; :mod:`sitl_sim.launch.secure` writes them for a
``swarm sitl --secure`` run, and a real deployment writes the same with its own
certificates (README, *Faults and security*). Every process holds a certificate signed by
the swarm's certificate authority, whose common name says who it is
(:func:`common_name`). The router admits only such certificates (``enable_mtls``) and
applies the list (:func:`access_control`), default deny:

* every member may subscribe, query and read liveliness under the mission's namespace,
  and the router delivers what is published there;
* the agent of UAV ``k`` alone may publish ``obs/k``, ``plan/k``, ``state/k``,
  ``digest/k``, ``area/k``, ``targets/k`` and ``clock/hold/k``, hold the token ``alive/k``
  and serve ``hist/k``;
* the world alone may publish ``detect/*``, the ``clock`` and ``sim/targets``, and serve
  ``readings/*``; vehicle ``k`` alone ``truth/k`` and ``clock/hold/k``;
* nobody else may publish swarm keys at all (a viewer reads only).
"""

from __future__ import annotations

from typing import Any

from protocol.keys import KeySpace, Kind

#: what reading takes: subscriptions, queries (gets) and liveliness
READ_MESSAGES = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query",
                 "query")
#: what the router forwards to the readers
DELIVER_MESSAGES = ("put", "delete", "reply", "liveliness_token")
#: what a publisher sends in
PUBLISH_MESSAGES = ("put", "delete")

ROLES = ("world", "vehicle", "agent", "view")


def common_name(role: str, uav: int | None = None) -> str:
    """The certificate common name of a process: ``world``, ``vehicle3``, ``agent3``,
    ``view``."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}")
    return role if uav is None else f"{role}{int(uav)}"


def _rule(rid: str, messages: tuple[str, ...], flows: tuple[str, ...],
          keys: list[str]) -> dict[str, Any]:
    return {"id": rid, "messages": list(messages), "flows": list(flows),
            "permission": "allow", "key_exprs": keys}


def access_control(keys: KeySpace, n_uavs: int) -> dict[str, Any]:
    """The router's ``access_control`` for a swarm of ``n_uavs`` (see the module docstring)."""
    everything = [keys.everything()]
    rules = [_rule("read", READ_MESSAGES, ("ingress", "egress"), everything),
             _rule("deliver", DELIVER_MESSAGES, ("egress",), everything),
             _rule("world", PUBLISH_MESSAGES, ("ingress",),
                   [keys.wildcard(Kind.DETECT), keys.clock(), keys.sim_targets()]),
             _rule("world-readings", ("declare_queryable", "reply"), ("ingress",),
                   [keys.wildcard(Kind.READINGS)])]
    subjects = [{"id": "world", "cert_common_names": [common_name("world")]},
                {"id": "view", "cert_common_names": [common_name("view")]}]
    policies = [{"rules": ["read", "deliver", "world", "world-readings"], "subjects": ["world"]},
                {"rules": ["read", "deliver"], "subjects": ["view"]}]
    for k in range(n_uavs):
        own = [keys.obs(k), keys.plan(k), keys.state(k), keys.digest(k), keys.area(k),
               keys.targets(k), keys.clock_hold(k)]
        rules += [_rule(f"agent{k}", PUBLISH_MESSAGES, ("ingress",), own),
                  _rule(f"agent{k}-token", ("liveliness_token",), ("ingress",),
                        [keys.alive(k)]),
                  _rule(f"agent{k}-hist", ("declare_queryable", "reply"), ("ingress",),
                        [keys.hist(k)]),
                  _rule(f"vehicle{k}", PUBLISH_MESSAGES, ("ingress",),
                        [keys.truth(k), keys.clock_hold(k)])]
        for role in ("agent", "vehicle"):
            cn = common_name(role, k)
            subjects.append({"id": cn, "cert_common_names": [cn]})
        policies += [{"rules": ["read", "deliver", f"agent{k}", f"agent{k}-token",
                                f"agent{k}-hist"], "subjects": [f"agent{k}"]},
                     {"rules": ["read", "deliver", f"vehicle{k}"], "subjects": [f"vehicle{k}"]}]
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def tls_link(ca_pem: str, cert_pem: str, key_pem: str, *, listen: bool) -> dict[str, Any]:
    """``transport/link/tls`` for mutual TLS: the CA that signs every member, and this
    process's certificate and key (as the listener, or as the connecting side)."""
    side = "listen" if listen else "connect"
    return {"root_ca_certificate": ca_pem, f"{side}_certificate": cert_pem,
            f"{side}_private_key": key_pem, "enable_mtls": True}


def router_config(listen: str, tls: dict[str, Any], acl: dict[str, Any]) -> dict[str, Any]:
    """A router's zenoh config: listen on ``tls/...`` only, mutual TLS, the list."""
    return {"mode": "router", "listen": {"endpoints": [listen]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"tls": tls}}, "access_control": acl}


def client_config(connect: str, tls: dict[str, Any]) -> dict[str, Any]:
    """A member's zenoh config: a client of the router at ``tls/...``, mutual TLS."""
    return {"mode": "client", "connect": {"endpoints": [connect]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"tls": tls}}}
