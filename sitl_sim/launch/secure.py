"""``swarm sitl --secure``'s throwaway certificate authority and the Zenoh files it signs.

Uses the ``openssl`` command (a certificate per process, EC P-256, valid 2 days, common
name from :func:`protocol.zenoh_security.common_name`, subject alternative names
``localhost`` and ``127.0.0.1`` so that a TLS client can check the router's name) and writes
into ``DIR/pki/`` (keys mode 0600) and ``DIR/zenoh/<name>.json5``: the router's config, with
the access-control list, and every member's. Raises :class:`SitlError` when ``openssl``
fails.
"""

from __future__ import annotations

import json
import os
import subprocess
from collections.abc import Sequence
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

_EXT = ("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
        "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n")


def _openssl(*args: str) -> None:
    try:
        subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as exc:
        err = getattr(exc, "stderr", b"") or b""
        raise SitlError(f"openssl {args[0]} failed: {exc} {err.decode(errors='replace')[:200]}"
                        ) from None


def make_pki(pki: Path, names: Sequence[str]) -> dict[str, tuple[Path, Path]]:
    """A CA (``ca.pem``) and a certificate and key per name; returns name -> (cert, key)."""
    pki.mkdir(parents=True, exist_ok=True)
    ca, ca_key = pki / "ca.pem", pki / "ca.key"
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
             "-nodes", "-keyout", str(ca_key), "-out", str(ca), "-days", "2",
             "-subj", "/CN=swarm-search throwaway CA")
    ext = pki / "ext.cnf"
    ext.write_text(_EXT)
    out = {}
    for n in names:
        key, csr, crt = pki / f"{n}.key", pki / f"{n}.csr", pki / f"{n}.pem"
        _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
                 "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={n}")
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca), "-CAkey", str(ca_key),
                 "-CAcreateserial", "-out", str(crt), "-days", "2", "-extfile", str(ext))
        csr.unlink()
        os.chmod(key, 0o600)
        out[n] = (crt, key)
    os.chmod(ca_key, 0o600)
    return out


def write_zenoh_files(out: Path, keys: KeySpace, n_uavs: int,
                      port: int) -> tuple[str, dict[str, Path], str]:
    """Certificates for the router and every member (the world, the view, each vehicle and
    agent), and their zenoh JSON5 files; returns (the router's file, member name -> file,
    the endpoint the members connect to)."""
    members = [common_name("world"), common_name("view"),
               *(common_name(r, i) for r in ("vehicle", "agent") for i in range(n_uavs))]
    certs = make_pki(out / "pki", ["router", *members])
    ca = str(out / "pki" / "ca.pem")
    zdir = out / "zenoh"
    zdir.mkdir(parents=True, exist_ok=True)
    crt, key = certs["router"]
    router = zdir / "router.json5"
    router.write_text(json.dumps(router_config(
        f"tls/127.0.0.1:{port}", tls_link(ca, str(crt), str(key), listen=True),
        access_control(keys, n_uavs)), indent=1))
    connect = f"tls/localhost:{port}"
    files = {}
    for n in members:
        crt, key = certs[n]
        f = zdir / f"{n}.json5"
        f.write_text(json.dumps(client_config(connect, tls_link(ca, str(crt), str(key),
                                                                  listen=False)), indent=1))
        files[n] = f
    return str(router), files, connect
