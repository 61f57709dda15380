"""``swarm sitl --hosts N``: Linux network namespaces as hosts, and faults between them.

Host ``k`` (0 <= k < N) is the namespace ``swarm<tag>x<seq>h<k>`` with its loopback up and one
veth link to the launcher's namespace: ``10.213.(B+k).1`` on the launcher's side,
``10.213.(B+k).2`` inside, ``B`` the first block of ``N`` subnets no interface of the
machine uses yet (:func:`free_block`: two launches side by side get different ones). Each
host runs its own Zenoh router (``swarm router``), listening for its processes on
``127.0.0.1`` and connected to the launcher's router on ``10.213.(B+k).1``; the
routers form the swarm's network, and a UAV's vehicle and agent run on the same host (the
autopilot and its companion computer). ``tag`` is the launcher's pid, so that a later
launcher can tell a crashed run's namespaces (pid gone) and delete them
(:func:`clean_stale`).

Faults (:meth:`Hosts.loss`, :meth:`Hosts.partition`, :meth:`Hosts.heal`) are iptables
rules on the launcher's side of a host's link (this kernel has no ``tc netem``): random
loss with ``-m statistic --mode random --probability P -j DROP`` on what comes in from the
host and what goes out to it, and a partition as a plain DROP both ways. Zenoh runs over
TCP, so loss shows as retransmissions and delay, and a partition longer than the link lease
closes the session (the host's messages of that time are then lost, and anti-entropy
repairs the maps once it heals). Needs root; every call raises :class:`SitlError` saying
which command failed.
"""

from __future__ import annotations

import os
import re
import subprocess
from collections.abc import Sequence

from sitl_sim.errors import SitlError

_NAME = re.compile(r"swarm(\d+)x(\d+)h(\d+)$")
_SEQ = iter(range(1 << 30))  # Hosts made by this process (names are unique per launch)
ZENOH_PORT = 7447


def _run(*cmd: str, check: bool = True) -> str:
    try:
        r = subprocess.run(list(cmd), capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.SubprocessError) as exc:
        raise SitlError(f"{' '.join(cmd)}: {exc}") from None
    if check and r.returncode != 0:
        raise SitlError(f"{' '.join(cmd)} failed: {r.stderr.strip()[:300]}")
    return r.stdout


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale() -> list[str]:
    """Delete the namespaces of launchers that are gone; returns their names."""
    gone = []
    for line in _run("ip", "netns", "list", check=False).splitlines():
        name = line.split()[0] if line.split() else ""
        m = _NAME.fullmatch(name)
        if m and not _alive(int(m.group(1))):
            _run("ip", "netns", "del", name, check=False)
            gone.append(name)
    return gone


_ADDR = re.compile(r"\binet 10\.213\.(\d+)\.\d+/")


def free_block(n: int, used: set[int]) -> int:
    """The first ``B`` with subnets ``10.213.B .. 10.213.(B+n-1)`` all outside ``used``
    (third octets); SitlError if none is left."""
    for b in range(0, 256 - n + 1):
        if not any(b + k in used for k in range(n)):
            return b
    raise SitlError(f"--hosts {n}: no {n} free subnets left in 10.213.0.0/16")


def used_subnets() -> set[int]:
    """The third octets of the 10.213.x.y addresses on this machine's interfaces."""
    return {int(m.group(1)) for m in _ADDR.finditer(_run("ip", "-o", "-4", "addr", "show",
                                                         check=False))}


class Hosts:
    """``n`` namespaces as hosts (see the module docstring); :meth:`close` deletes them."""

    def __init__(self, n: int, tag: int | None = None) -> None:
        if not 1 <= n <= 200:
            raise SitlError(f"--hosts {n}: between 1 and 200")
        self.n = n
        self.tag = os.getpid() if tag is None else int(tag)
        self.seq = next(_SEQ) % 10
        self.names = [f"swarm{self.tag}x{self.seq}h{k}" for k in range(n)]
        self.rules: list[list[str]] = []  # installed iptables rules (to delete at close)
        clean_stale()
        self.block = free_block(n, used_subnets())
        try:
            for k in range(n):
                self._make(k)
        except SitlError:
            self.close()
            raise

    def veth(self, k: int) -> str:
        return f"v{self.tag % 100000}x{self.seq}h{k}"

    def gateway(self, k: int) -> str:
        """The launcher's address on host ``k``'s link."""
        return f"10.213.{self.block + k}.1"

    def address(self, k: int) -> str:
        """Host ``k``'s address on its link (its processes' ports are reached there)."""
        return f"10.213.{self.block + k}.2"

    def _make(self, k: int) -> None:
        ns, v = self.names[k], self.veth(k)
        _run("ip", "netns", "add", ns)
        _run("ip", "link", "add", v, "type", "veth", "peer", "name", "eth0", "netns", ns)
        _run("ip", "addr", "add", f"{self.gateway(k)}/24", "dev", v)
        _run("ip", "link", "set", v, "up")
        for cmd in (("ip", "link", "set", "lo", "up"),
                    ("ip", "addr", "add", f"{self.address(k)}/24", "dev", "eth0"),
                    ("ip", "link", "set", "eth0", "up")):
            _run("ip", "netns", "exec", ns, *cmd)

    def prefix(self, k: int) -> tuple[str, ...]:
        """The argv prefix that runs a command on host ``k``."""
        return ("ip", "netns", "exec", self.names[k])

    # ------------------------------------------------------------------ faults
    def _add(self, *rule: str) -> None:
        _run("iptables", "-I", *rule)
        self.rules.append(list(rule))

    def loss(self, k: int, p: float) -> None:
        """Drop a random fraction ``p`` of the packets to and from host ``k``."""
        if not 0.0 < p < 1.0:
            raise SitlError(f"loss probability {p} is not in (0, 1)")
        stat = ("-m", "statistic", "--mode", "random", "--probability", f"{p:.4f}", "-j", "DROP")
        self._add("INPUT", "-i", self.veth(k), *stat)
        self._add("OUTPUT", "-o", self.veth(k), *stat)

    def partition(self, k: int) -> None:
        """Cut host ``k`` off (every packet to and from it dropped)."""
        self._add("INPUT", "-i", self.veth(k), "-j", "DROP")
        self._add("OUTPUT", "-o", self.veth(k), "-j", "DROP")

    def heal(self, k: int | None = None) -> None:
        """Remove the fault rules of host ``k`` (None: of every host)."""
        keep = []
        for rule in self.rules:
            if k is None or self.veth(k) in rule:
                _run("iptables", "-D", *rule, check=False)
            else:
                keep.append(rule)
        self.rules = keep

    def close(self) -> None:
        self.heal()
        for k, ns in enumerate(self.names):
            # the link goes now, even if a straggler keeps the namespace alive a while
            _run("ip", "link", "del", self.veth(k), check=False)
            _run("ip", "netns", "del", ns, check=False)

    def __enter__(self) -> Hosts:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def host_of(uav: int, n_hosts: int) -> int:
    """The host a UAV's vehicle and agent run on: round robin."""
    return int(uav) % int(n_hosts)


#: the routers' link lease: a cut-off host's session (and its agents' liveliness) goes
#: after this, not after zenoh's default 10 s
LEASE_MS = 3000


def router_argv(hosts: Hosts, k: int, hub_port: int) -> Sequence[str]:
    """``swarm router`` flags for host ``k``: listen locally, connect to the launcher's."""
    return ("router", "--zenoh-listen", f"tcp/127.0.0.1:{ZENOH_PORT}", "--zenoh-listen",
            f"tcp/{hosts.address(k)}:{ZENOH_PORT}", "--zenoh-connect",
            f"tcp/{hosts.gateway(k)}:{hub_port}", "--no-zenoh-multicast",
            "--zenoh-lease-ms", str(LEASE_MS))
