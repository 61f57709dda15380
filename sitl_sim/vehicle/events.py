"""What the flight core tells the server to do: status texts and signals (:data:`Events`).

The :class:`~sitl_sim.vehicle.autopilot.Autopilot` never sends or holds anything itself;
each of its calls returns a tuple of these, in the order they happened, and the server acts
on them in that order:

* :class:`Text` -- a STATUSTEXT to send, with its rate-limit key and minimum gap;
* :attr:`Signal.REACHED` -- this step reached the guided target (the decision point);
* :attr:`Signal.HOLD` / :attr:`Signal.RELEASE` -- lockstep: hold the clock here / drop a
  hold (the server ignores a release while it holds nothing);
* :attr:`Signal.HOME_SET` -- the GPS fix came and home is set (send HOME_POSITION).

:class:`Outbox` collects them between two answers: the autopilot and its guided-target part
(:class:`~sitl_sim.vehicle.guided.GuidedTargets`) write to one outbox, and each call
returns what it holds (:meth:`Outbox.take`).
"""

from __future__ import annotations

import enum
from typing import NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink2


class Text(NamedTuple):
    """A STATUSTEXT for every link, sent unless ``key`` (default: the text) was sent less
    than ``min_gap_s`` sim seconds ago."""

    text: str
    severity: int = mavlink2.MAV_SEVERITY_INFO
    key: str | None = None
    min_gap_s: float = 1.0


class Signal(enum.Enum):
    """What happened, besides texts (see the module docstring)."""

    REACHED = "reached"
    HOLD = "hold"
    RELEASE = "release"
    HOME_SET = "home set"


Event = Text | Signal
Events = tuple[Event, ...]
#: a command's answer: (MAV_RESULT, what happened)
Outcome = tuple[int, Events]
NONE: Events = ()


class Outbox:
    """The events raised since the last :meth:`take`, in the order they happened."""

    def __init__(self) -> None:
        self._events: list[Event] = []

    def text(self, text: str, severity: int = mavlink2.MAV_SEVERITY_INFO,
             key: str | None = None, min_gap_s: float = 1.0) -> None:
        """A STATUSTEXT (see :class:`Text`)."""
        self._events.append(Text(text, severity, key, min_gap_s))

    def signal(self, signal: Signal) -> None:
        self._events.append(signal)

    def take(self) -> Events:
        """What was raised since the last call (:data:`NONE` if nothing), and empty."""
        if not self._events:
            return NONE
        out = tuple(self._events)
        self._events.clear()
        return out
