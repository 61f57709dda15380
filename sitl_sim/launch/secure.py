"""``swarm sitl --secure``'s throwaway certificate authority and the Zenoh files it signs.

Uses the ``openssl`` command (a certificate per process, EC P-256, valid 2 days, common
name from :func:`protocol.zenoh_security.common_name`, subject alternative names
``localhost`` and ``127.0.0.1`` so that a TLS client can check the router's name) and writes
into ``DIR/pki/`` (keys mode 0600) and ``DIR/zenoh/<name>.json5``: the router's config, with
the access-control list, and every member's; under ``--hosts`` also each host's router's
(mutual TLS to the launcher's router, the same list for its own members). Raises
:class:`SitlError` when ``openssl`` fails.
"""

from __future__ import annotations

import json
import os
import subprocess
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from protocol.keys import KeySpace
from protocol.zenoh_security import (
    access_control,
    client_config,
    common_name,
    router_config,
    tls_link,
)
from sitl_sim.errors import SitlError
from sitl_sim.launch.netns import LEASE_MS, ZENOH_PORT, Hosts, host_of

_EXT = ("subjectAltName=DNS:localhost,IP:127.0.0.1{ips}\nbasicConstraints=CA:FALSE\n"
        "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n")


def _openssl(*args: str) -> None:
    try:
        subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as exc:
        err = getattr(exc, "stderr", b"") or b""
        raise SitlError(f"openssl {args[0]} failed: {exc} {err.decode(errors='replace')[:200]}"
                        ) from None


def make_pki(pki: Path, names: Sequence[str],
             ips: Mapping[str, Sequence[str]] | None = None) -> dict[str, tuple[Path, Path]]:
    """A CA (``ca.pem``) and a certificate and key per name, each valid for ``localhost``,
    ``127.0.0.1`` and the name's ``ips`` (a router's addresses on its hosts' links);
    returns name -> (cert, key)."""
    pki.mkdir(parents=True, exist_ok=True)
    ca, ca_key = pki / "ca.pem", pki / "ca.key"
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
             "-nodes", "-keyout", str(ca_key), "-out", str(ca), "-days", "2",
             "-subj", "/CN=swarm-search throwaway CA")
    out = {}
    for n in names:
        key, csr, crt = pki / f"{n}.key", pki / f"{n}.csr", pki / f"{n}.pem"
        ext = pki / f"{n}.cnf"
        ext.write_text(_EXT.format(ips="".join(f",IP:{a}" for a in (ips or {}).get(n, ()))))
        _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
                 "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={n}")
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca), "-CAkey", str(ca_key),
                 "-CAcreateserial", "-out", str(crt), "-days", "2", "-extfile", str(ext))
        csr.unlink()
        ext.unlink()
        os.chmod(key, 0o600)
        out[n] = (crt, key)
    os.chmod(ca_key, 0o600)
    return out


def write_zenoh_files(out: Path, keys: KeySpace, n_uavs: int, port: int,
                      hosts: Hosts | None = None) -> ZenohFiles:
    """Certificates for the launcher's router and every member (the world, the view, each
    vehicle and agent) and their zenoh JSON5 files. Under ``--hosts`` (``hosts``) also one
    router per host: it listens in its namespace (its loopback, for its members, and its
    address), connects to the launcher's router on its link's gateway, and applies the list
    to its own members; the routers admit one another (``routerK`` and ``router``) as relays.
    The vehicles and agents of host ``k`` connect to host ``k``'s router."""
    n_hosts = 0 if hosts is None else hosts.n
    routers = [common_name("router", k) for k in range(n_hosts)]
    members = [common_name("world"), common_name("view"),
               *(common_name(r, i) for r in ("vehicle", "agent") for i in range(n_uavs))]
    # the launcher's router is reached on every link's gateway, host k's on its address
    gateways = [] if hosts is None else [hosts.gateway(k) for k in range(n_hosts)]
    addresses = [] if hosts is None else [hosts.address(k) for k in range(n_hosts)]
    ips = {"router": gateways, **{r: [a] for r, a in zip(routers, addresses, strict=True)}}
    certs = make_pki(out / "pki", ["router", *routers, *members], ips)
    ca = str(out / "pki" / "ca.pem")
    zdir = out / "zenoh"
    zdir.mkdir(parents=True, exist_ok=True)
    crt, key = certs["router"]
    hub = zdir / "router.json5"
    hub_listen = [f"tls/{a}:{port}" for a in ("127.0.0.1", *gateways)]
    hub.write_text(json.dumps(router_config(
        hub_listen, tls_link(ca, str(crt), str(key), listen=True),
        access_control(keys, n_uavs, tuple(routers)),
        lease_ms=LEASE_MS if hosts else None), indent=1))
    host_files = []
    for r, addr, gw in zip(routers, addresses, gateways, strict=True):
        crt, key = certs[r]
        f = zdir / f"{r}.json5"
        f.write_text(json.dumps(router_config(
            [f"tls/127.0.0.1:{ZENOH_PORT}", f"tls/{addr}:{ZENOH_PORT}"],
            tls_link(ca, str(crt), str(key), listen=True, connect=True),
            access_control(keys, n_uavs, ("router",)),
            connect=[f"tls/{gw}:{port}"], lease_ms=LEASE_MS), indent=1))
        host_files.append(f)
    connect = f"tls/localhost:{port}"
    files = {}
    for n in members:
        crt, key = certs[n]
        on_host = None
        if hosts is not None and n.startswith(("vehicle", "agent")):
            on_host = host_of(int(n.removeprefix("vehicle").removeprefix("agent")), n_hosts)
        to = connect if on_host is None else f"tls/localhost:{ZENOH_PORT}"
        f = zdir / f"{n}.json5"
        f.write_text(json.dumps(client_config(to, tls_link(ca, str(crt), str(key),
                                                             listen=False)), indent=1))
        files[n] = f
    return ZenohFiles(str(hub), files, connect, tuple(host_files))


@dataclass(frozen=True)
class ZenohFiles:
    """What :func:`write_zenoh_files` wrote: the launcher's router's config file, each
    member's (by name), the endpoint the launcher's members connect to, and each host's
    router's (``--hosts``)."""

    router: str
    members: dict[str, Path]
    endpoint: str
    host_routers: tuple[Path, ...] = ()
