"""Network namespaces as hosts: made, reachable, cut off and healed by iptables, cleaned up.

Real namespaces and iptables (the tests run as root, as ``swarm sitl --hosts`` must)."""

from __future__ import annotations

import os
import subprocess

import pytest
from conftest import needs

from sitl_sim.errors import SitlError
from sitl_sim.launch.netns import Hosts, clean_stale, host_of


def _ping(h: Hosts, k: int) -> bool:
    r = subprocess.run([*h.prefix(k), "ping", "-c", "1", "-W", "1", h.gateway(k)],
                       capture_output=True)
    return r.returncode == 0


def _netns() -> str:
    return subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout


@needs("ip", "iptables", "ping", root=True)
def test_a_host_is_reachable_cut_off_healed_and_deleted() -> None:
    with Hosts(2) as h:
        assert all(n in _netns() for n in h.names)
        assert _ping(h, 0) and _ping(h, 1)
        h.partition(1)
        assert _ping(h, 0) and not _ping(h, 1)
        h.heal(1)
        assert _ping(h, 1) and h.rules == []
        h.loss(0, 0.5)
        assert len(h.rules) == 2
    assert not any(n in _netns() for n in h.names)
    assert "statistic" not in subprocess.run(["iptables", "-S"], capture_output=True,
                                             text=True).stdout


@needs("ip", root=True)
def test_a_crashed_launchers_namespaces_are_cleaned_up() -> None:
    dead = 2**22 + 12345  # no such pid (above the default pid_max)
    subprocess.run(["ip", "netns", "add", f"swarm{dead}x0h0"], check=True)
    mine = Hosts(1)
    try:
        assert f"swarm{dead}x0h0" not in _netns()  # Hosts() cleaned it first
        assert mine.names[0].startswith(f"swarm{os.getpid()}x") and mine.names[0] in _netns()
        assert clean_stale() == []  # a live launcher's are kept
    finally:
        mine.close()


@needs("ip", root=True)
def test_bad_input() -> None:
    with pytest.raises(SitlError):
        Hosts(0)
    with Hosts(1) as h, pytest.raises(SitlError):
        h.loss(0, 1.5)
    assert [host_of(u, 3) for u in range(5)] == [0, 1, 2, 0, 1]


def test_bad_router_and_hosts_flags_are_refused_naming_them(capsys: pytest.CaptureFixture[str]
                                                             ) -> None:
    from autonomy.cli import main

    assert main(["router", "--zenoh-mode", "peer"]) == 2
    assert "router mode" in capsys.readouterr().out
    assert main(["router", "--zenoh-listen", "not-an-endpoint"]) == 2
    assert "not-an-endpoint" in capsys.readouterr().out
    assert main(["sitl", "--hosts", "500", "--no-progress"]) == 2
    assert "hosts" in capsys.readouterr().err


def test_hosts_take_the_first_block_of_subnets_nobody_uses() -> None:
    from sitl_sim.launch.netns import free_block

    assert free_block(4, set()) == 0
    assert free_block(4, {0, 1, 2}) == 3  # another launch's three hosts
    assert free_block(2, {1, 4}) == 2
    with pytest.raises(SitlError, match="no 3 free subnets"):
        free_block(3, set(range(0, 256, 2)))
