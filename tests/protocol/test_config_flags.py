"""The flags every command shares: ``--<component>-set``, the Zenoh flags, ``--clock``."""

from __future__ import annotations

import argparse

import pytest

from protocol.clock import SystemClock, add_clock_argument, clock_start_from_args
from protocol.config import add_set_argument, parse_overrides, set_overrides
from protocol.errors import ConfigError
from protocol.mission import decision_step
from protocol.zenoh_cfg import add_zenoh_arguments, zenoh_config_from_args


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(exit_on_error=False)
    add_set_argument(p, "search")
    add_zenoh_arguments(p)
    add_clock_argument(p, default="zenoh", local="a test")
    return p


def test_set_flags_parse_into_nested_overrides() -> None:
    args = _parser().parse_args(["--search-set", "horizon=4", "--search-set", "a.b=x"])
    assert set_overrides(args, "search") == {"horizon": "4", "a": {"b": "x"}}
    assert set_overrides(args, "agent") == {}  # a flag the command does not have


def test_bad_set_flags_and_components_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="key=value"):
        parse_overrides(["horizon"])
    with pytest.raises(ConfigError, match="no --boat-set flag"):
        add_set_argument(argparse.ArgumentParser(), "boat")


def test_zenoh_flags_build_a_checked_config() -> None:
    p = _parser()
    z = zenoh_config_from_args(p.parse_args(
        ["--zenoh-mode", "client", "--zenoh-connect", "tcp/127.0.0.1:7447",
         "--no-zenoh-multicast", "--zenoh-lease-ms", "1000"]))
    assert (z.mode, z.connect, z.multicast_scouting, z.lease_ms) == (
        "client", ("tcp/127.0.0.1:7447",), False, 1000)
    assert zenoh_config_from_args(p.parse_args([])).mode is None  # zenoh's defaults
    with pytest.raises(ConfigError, match="lease_ms"):
        zenoh_config_from_args(p.parse_args(["--zenoh-lease-ms", "5"]))
    with pytest.raises(ConfigError, match="proto/address"):
        zenoh_config_from_args(p.parse_args(["--zenoh-connect", "127.0.0.1:7447"]))


def test_clock_flag_takes_only_the_shared_values() -> None:
    p = _parser()
    assert p.parse_args([]).clock == "zenoh"
    assert p.parse_args(["--clock", "local"]).clock == "local"
    assert p.parse_args(["--clock", "system"]).clock == "system"
    with pytest.raises(argparse.ArgumentError):
        p.parse_args(["--clock", "vehicle"])


def test_system_clock_counts_from_the_mission_start() -> None:
    p = _parser()
    a = p.parse_args(["--clock", "system", "--mission-start", "2026-12-16T10:00:00Z"])
    start = clock_start_from_args(a)
    assert start == 1797415200.0
    assert clock_start_from_args(p.parse_args(["--clock", "system", "--mission-start",
                                               "1797415200.5"])) == 1797415200.5
    assert clock_start_from_args(p.parse_args(["--clock", "zenoh"])) is None
    with pytest.raises(ConfigError, match="--mission-start: --clock system needs"):
        clock_start_from_args(p.parse_args(["--clock", "system"]))
    with pytest.raises(ConfigError, match="no time zone"):
        clock_start_from_args(p.parse_args(["--clock", "system", "--mission-start",
                                            "2026-12-16T10:00:00"]))
    with pytest.raises(ConfigError, match="neither UNIX seconds nor"):
        clock_start_from_args(p.parse_args(["--clock", "system", "--mission-start",
                                            "tomorrow"]))
    utc = [start - 5.0]
    c = SystemClock(start, utc=lambda: utc[0])
    assert c.now_s() == -5.0 and c.speedup == 1.0
    utc[0] = start + 62.5
    assert c.now_s() == 62.5 and decision_step(c.now_s(), 25.0) == 2
    c.hold("vehicle1")  # real time does not wait
    assert c.now_s() == 62.5
    with pytest.raises(ValueError, match="not a UNIX time"):
        SystemClock(float("nan"))
