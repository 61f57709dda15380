"""Commands waiting for their COMMAND_ACK: retries when an ACK is missing, refusals said once.

Pure (no sockets, no clock: every call takes the caller's wall time, monotonic).
:class:`CommandTracker` keeps the last command sent of each id (a newer one of the same id
supersedes it, as a new guided point supersedes the old). A command with no ACK after
``timeout_wall_s`` is due again (:meth:`CommandTracker.due`), at most ``retries`` times,
then given up; an ACK that is not ACCEPTED is a refusal. ArduPilot handles repeats of the
same command harmlessly, which is what makes a retry safe.

It counts in :class:`autonomy.agent.counters.AckCounts`: ``ack_retries``, ``ack_lost``
(given up), ``commands_refused`` and ``refused`` per command id.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from autonomy.agent.counters import AckCounts


@dataclass
class _Pending:
    msg: Any
    sent_wall: float
    tries: int


class CommandTracker:
    """The agent's commands in flight (see the module docstring)."""

    def __init__(self, counts: AckCounts, *, timeout_wall_s: float, retries: int) -> None:
        self.counts = counts
        self.timeout_wall_s = timeout_wall_s
        self.retries = retries
        self.pending: dict[int, _Pending] = {}

    def sent(self, command: int, msg: Any, wall: float) -> None:
        """``msg`` (COMMAND_LONG or COMMAND_INT ``command``) went out at ``wall``."""
        self.pending[command] = _Pending(msg, wall, 0)

    def on_ack(self, command: int, result: int) -> bool | None:
        """An ACK for ``command``: True accepted, False refused (counted), None if nothing
        of that id was waiting (a duplicate, or someone else's command)."""
        if self.pending.pop(command, None) is None:
            return None
        if result in (mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_IN_PROGRESS):
            return True
        self.counts.commands_refused += 1
        self.counts.refused[command] = self.counts.refused.get(command, 0) + 1
        return False

    def due(self, wall: float) -> list[Any]:
        """Commands to send again now (their ACK is overdue); the ones out of retries are
        dropped and counted in ``ack_lost``."""
        out = []
        for cmd, p in list(self.pending.items()):
            if wall - p.sent_wall < self.timeout_wall_s:
                continue
            if p.tries >= self.retries:
                del self.pending[cmd]
                self.counts.ack_lost += 1
                continue
            p.tries += 1
            p.sent_wall = wall
            self.counts.ack_retries += 1
            out.append(p.msg)
        return out

    def clear(self) -> None:
        """The link went down: nothing is waiting any more."""
        self.pending.clear()
