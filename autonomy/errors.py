"""Exceptions of the ``autonomy`` package.

Everything the search core raises on bad input derives from :class:`AutonomyError`,
so an agent loop can ``except AutonomyError``, log why and carry on with its map intact
(every check runs before any state is modified).
"""

from __future__ import annotations


class AutonomyError(Exception):
    """Base class of every error raised by the autonomy package."""


class ObservationError(AutonomyError, ValueError):
    """Observations are malformed: wrong shapes, cells outside the grid, wrong step."""


class MapError(AutonomyError, ValueError):
    """A map (prior, kernel, CIM arrays) has the wrong shape or invalid values."""


class PlanningError(AutonomyError):
    """No admissible plan exists (the UAV's state is outside the viability kernel)."""


class AgentError(AutonomyError):
    """The agent core got an impossible request (bad UAV id, illegal plan, bad start)."""
