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
* nobody else may publish swarm keys at all (a viewer reads only);
* routers of other hosts (``routers``: the common names of the swarm's other routers, each
  admitted by its own certificate) relay everything under the namespace: each router
  enforces the list on the members connected to it, and trusts the routers it meshes with.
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

ROLES = ("world", "vehicle", "agent", "view", "router")
#: what a router relays for the members behind it
RELAY_MESSAGES = ("put", "delete", "declare_queryable", "reply", "liveliness_token",
                  *READ_MESSAGES)


def common_name(role: str, uav: int | None = None) -> str:
    """The certificate common name of a process: ``world``, ``vehicle3``, ``agent3``,
    ``view``, ``router`` (the launcher's), ``router1`` (host 1's)."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}")
    return role if uav is None else f"{role}{int(uav)}"


def _rule(rid: str, messages: tuple[str, ...], flows: tuple[str, ...],
          keys: list[str]) -> dict[str, Any]:
    return {"id": rid, "messages": list(messages), "flows": list(flows),
            "permission": "allow", "key_exprs": keys}


def access_control(keys: KeySpace, n_uavs: int,
                   routers: tuple[str, ...] = ()) -> dict[str, Any]:
    """A router's ``access_control`` for a swarm of ``n_uavs`` (see the module docstring);
    ``routers``: the common names of the routers it meshes with."""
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
    if routers:
        rules.append(_rule("relay", RELAY_MESSAGES, ("ingress", "egress"), everything))
        subjects.append({"id": "routers", "cert_common_names": list(routers)})
        policies.append({"rules": ["relay"], "subjects": ["routers"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def tls_link(ca_pem: str, cert_pem: str, key_pem: str, *, listen: bool,
             connect: bool = False) -> dict[str, Any]:
    """``transport/link/tls`` for mutual TLS: the CA that signs every member, and this
    process's certificate and key (as the listener, as the connecting side, or both: a
    router that also connects to another)."""
    out: dict[str, Any] = {"root_ca_certificate": ca_pem, "enable_mtls": True}
    sides = [s for s, on in (("listen", listen), ("connect", connect or not listen)) if on]
    for side in sides:
        out[f"{side}_certificate"] = cert_pem
        out[f"{side}_private_key"] = key_pem
    return out


def router_config(listen: str | list[str], tls: dict[str, Any], acl: dict[str, Any], *,
                  connect: list[str] | None = None,
                  lease_ms: int | None = None) -> dict[str, Any]:
    """A router's zenoh config: listen on ``tls/...`` only, mutual TLS, the list; it may
    also connect to other routers (``connect``) and bound a silent link (``lease_ms``)."""
    cfg: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": [listen] if isinstance(listen, str) else list(listen)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tls": tls}}, "access_control": acl}
    if connect:
        cfg["connect"] = {"endpoints": list(connect)}
    if lease_ms is not None:
        cfg["transport"]["link"]["tx"] = {"lease": int(lease_ms)}
    return cfg


def client_config(connect: str, tls: dict[str, Any]) -> dict[str, Any]:
    """A member's zenoh config: a client of the router at ``tls/...``, mutual TLS."""
    return {"mode": "client", "connect": {"endpoints": [connect]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"tls": tls}}}
