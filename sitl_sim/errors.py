"""Exceptions of the ``sitl_sim`` package."""

from __future__ import annotations


class SimError(Exception):
    """Base class of the simulator's errors."""


class ScenarioError(SimError):
    """A scenario cannot be found or does not describe a valid world."""

