"""The flags every command shares: ``--<component>-set``, the Zenoh flags, ``--clock``."""

from __future__ import annotations

import argparse

import pytest

from protocol.clock import add_clock_argument
from protocol.config import add_set_argument, parse_overrides, set_overrides
from protocol.errors import ConfigError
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
    with pytest.raises(argparse.ArgumentError):
        p.parse_args(["--clock", "vehicle"])
