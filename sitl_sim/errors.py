"""Exceptions of the ``sitl_sim`` package."""

from __future__ import annotations


class SimError(Exception):
    """Base class of the simulator's errors."""


class SitlError(SimError):
    """The multi-process SITL swarm (``swarm sitl``) cannot start or run."""


class PortInUseError(SitlError):
    """A TCP/UDP port the swarm needs is already taken."""


class PreflightError(SitlError):
    """A vehicle did not connect, arm, take off or enter GUIDED within its timeout."""


class ArduPilotError(SimError):
    """A real ArduPilot SITL instance cannot be started, reached or stopped."""


class ArduPilotNotFound(ArduPilotError):
    """No ArduPilot SITL binaries where ``SWARM_ARDUPILOT_DIR`` (or the folder given) points."""


class SpeedupRefused(SitlError):
    """The machine cannot carry the swarm at the speedup asked for (the message names the
    speedup it would carry; ``carried``, when known, is that speedup)."""

    def __init__(self, message: str, carried: float | None = None) -> None:
        super().__init__(message)
        self.carried = carried
