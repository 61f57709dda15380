"""What one agent process is told on its command line: :class:`AgentOptions`, checked.

Built by :func:`autonomy.agent.cli.options_from_args` from the flags; the configurations
the options name (scenario, ``[agent]`` TOML, ``--*-set`` overrides, intel file, signing
key) are loaded from them by the CLI and handed to the process beside the options.
A bad value is a :class:`protocol.config.ConfigError` naming the field and its flag.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol.clock import CLOCK_SOURCES
from protocol.config import ConfigError
from protocol.zenoh_cfg import DEFAULT_MISSION, ZenohConfig

#: the highest UAV id (its sysid, id + 1, must stay below the GCS's 255)
MAX_INSTANCE = 250


def default_mavlink_url(instance: int) -> str:
    """Vehicle ``instance``'s companion port (SITL layout: SERIAL1 = 5762 + 10 I)."""
    return f"tcp:127.0.0.1:{5762 + 10 * instance}"


@dataclass(frozen=True)
class AgentOptions:
    """The flags of ``swarm agent``, typed (the field's flag in brackets)."""

    instance: int  # [--instance] UAV id I; its vehicle is sysid I + 1
    mavlink_url: str  # [--mavlink] MAVProxy-style URL of the vehicle's companion port
    scenario: str = "paper"  # [--scenario] bundled name, scenario or mission TOML file
    intel_path: Path | None = None  # [--intel] intelligence report JSON (None: the mission's)
    seed: int = 0  # [--seed] recorded in the report (the agent draws nothing)
    out_dir: Path | None = None  # [--out] directory for agent<I>.json / agent<I>_cim.npz
    steps: int = 0  # [--steps] stop commanding after this many decisions (0: never)
    keep_merging: bool = False  # [--keep-merging] after --steps keep merging until SIGTERM
    clock: str = "system"  # [--clock] system (UTC) | zenoh (the shared clock) | local
    mission_start_unix_s: float | None = None  # [--mission-start] --clock system's start
    signing_key_path: Path | None = None  # [--signing-key] MAVLink 2 signing key file
    config_path: Path | None = None  # [--config] TOML file with an [agent] table
    scenario_set: Mapping[str, Any] = field(default_factory=dict)  # [--scenario-set]
    search_set: Mapping[str, Any] = field(default_factory=dict)  # [--search-set]
    agent_set: Mapping[str, Any] = field(default_factory=dict)  # [--agent-set]
    mission: str = DEFAULT_MISSION  # [--mission] the Zenoh key namespace swarm/<mission>
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)  # [--zenoh-*]

    def __post_init__(self) -> None:
        if isinstance(self.instance, bool) or not isinstance(self.instance, int) or \
                not 0 <= self.instance <= MAX_INSTANCE:
            raise ConfigError(f"instance (--instance): {self.instance!r} is not in "
                              f"0..{MAX_INSTANCE}")
        if not isinstance(self.mavlink_url, str) or not self.mavlink_url.strip():
            raise ConfigError(f"mavlink_url (--mavlink): {self.mavlink_url!r} is empty")
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 0:
            raise ConfigError(f"steps (--steps): {self.steps!r} must be an integer >= 0")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ConfigError(f"seed (--seed): {self.seed!r} is not an integer")
        if self.clock not in CLOCK_SOURCES:
            raise ConfigError(f"clock (--clock): {self.clock!r} is not one of "
                              f"{list(CLOCK_SOURCES)}")
        if self.clock == "system" and self.mission_start_unix_s is None:
            raise ConfigError("mission_start_unix_s (--mission-start): --clock system needs "
                              "the UTC time every agent counts its decision steps from")

    @property
    def sysid(self) -> int:
        """The vehicle's MAVLink system id (the agent's too)."""
        return self.instance + 1
