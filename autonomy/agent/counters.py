"""The agent's tally: typed counts per concern, the rejections by reason, their JSON form.

:class:`AgentCounters` holds one group of ``int`` fields per part of the agent; each part
gets (and counts in) its own group: :class:`LinkCounts` the vehicle link
(:mod:`autonomy.agent.link`), :class:`ActionCounts` its commands, :class:`StreamCounts` its
telemetry requests (:mod:`autonomy.agent.streams`), :class:`AckCounts` the
commands' ACKs (:mod:`autonomy.agent.acks`), :class:`FenceCounts` the fence reader
(:mod:`autonomy.agent.fence`), :class:`BusCounts` the Zenoh side
(:mod:`autonomy.agent.bus`), :class:`HistoryCounts` the history service
(:mod:`autonomy.agent.repair`), :class:`OperatorCounts` the operator channel
(:mod:`autonomy.agent.operator`), :class:`IntakeCounts` and :class:`LoopCounts` the process
(:mod:`autonomy.agent.process`). :class:`Rejections` counts refused inputs per reason
and logs each.

:meth:`AgentCounters.as_dict` is the ``counters`` object of ``agent<I>.json``: one flat
``name -> count`` mapping whose names are the fields' names (``decisions``, ``setpoints``,
``speed_commands``, ...) plus ``refused_<command id>`` per refused MAVLink command.
"""

from __future__ import annotations

import dataclasses
import logging
from collections import Counter
from dataclasses import dataclass, field

log = logging.getLogger("swarm.agent")


@dataclass
class LinkCounts:
    """The vehicle link: connections, losses, parameters, commanding changes."""

    connects: int = 0
    connect_failures: int = 0
    link_losses: int = 0
    params_missing: int = 0  # parameters the vehicle never answered for
    params_rejected: int = 0  # parameter values ignored (not finite)
    gcs_commands: int = 0  # commands for the companion computer (ACKed UNSUPPORTED)
    resumes: int = 0  # commanding (re)started
    pauses: int = 0  # commanding stopped


@dataclass
class ActionCounts:
    """What the agent sent its vehicle."""

    setpoints: int = 0
    statustext: int = 0
    speed_commands: int = 0
    speed_refused: int = 0
    heartbeats: int = 0


@dataclass
class StreamCounts:
    """The telemetry requests (:mod:`autonomy.agent.streams`): accepted, refused, lost."""

    streams_asked: int = 0  # a stream the agent reads, accepted at its interval
    streams_quieted: int = 0  # an unread stream turned off
    streams_refused: int = 0  # a request the vehicle refused
    streams_unanswered: int = 0  # a request without an ACK after its retries
    streams_reasked: int = 0  # everything asked again (a reboot, a silent position stream)


@dataclass
class AckCounts:
    """Commands waiting for their COMMAND_ACK; ``refused`` per MAVLink command id."""

    ack_retries: int = 0
    ack_lost: int = 0  # given up after the retries
    commands_refused: int = 0
    refused: dict[int, int] = field(default_factory=dict)


@dataclass
class FenceCounts:
    """Downloads of the vehicle's geofence."""

    fence_downloads: int = 0
    fence_download_failures: int = 0
    fence_retries: int = 0
    #: PARAM_VALUE FENCE_TOTAL heard (ArduPilot's word that it stored a fence)
    fence_announcements: int = 0
    #: downloads the fallback poll started
    fence_polls: int = 0


@dataclass
class BusCounts:
    """The Zenoh side: messages, peers' liveliness, queries."""

    msgs_sent: int = 0
    msgs_received: int = 0
    publish_errors: int = 0  # a put, get or reply that failed
    peers_joined: int = 0
    peers_lost: int = 0
    history_asked: int = 0
    history_answered: int = 0
    readings_asked: int = 0  # own readings asked again of the world


@dataclass
class IntakeCounts:
    """What the agent took in and merged."""

    own_obs: int = 0  # own looks accepted
    detector_readings: int = 0  # readings of the detector input accepted
    readings_resent: int = 0  # readings that came as answers to a re-ask
    peer_obs: int = 0  # peers' looks accepted
    peer_plans: int = 0


@dataclass
class HistoryCounts:
    """The history service: joins, repairs, anti-entropy."""

    history_looks_new: int = 0
    history_looks_known: int = 0
    refinalized: int = 0
    digest_mismatches: int = 0


@dataclass
class OperatorCounts:
    """Search areas from the peers, targets told to the operator."""

    peer_areas: int = 0
    targets_announced: int = 0


@dataclass
class LoopCounts:
    """The decisions and what they flew."""

    decisions: int = 0
    decision_errors: int = 0
    obs_wait_timeouts: int = 0  # decided without an own reading of the cell
    position_wait_timeouts: int = 0  # decided without a position inside the radius
    pass_reached: int = 0  # near misses that started a decision
    plan_climbs: int = 0  # decisions whose next legs pass near a lower-id peer's
    altitude_changes: int = 0
    separation_alerts: int = 0  # predicted conflicts that made this UAV climb
    rejoined: int = 0


#: reasons counted as they are
REASONS = frozenset({"key", "uav", "uav_mismatch", "type", "area", "hist_query", "detect"})
#: families of reasons, ``<prefix><the refusing part's own reason>``: a reading of the
#: detector input (:data:`autonomy.agent.detector.REASONS`, ``nan``, ``out_of_area``, a
#: decode error's name), a peer's looks or plan refused by the core, a history answer
#: refused by the repair
FAMILIES = ("detect_", "obs_", "plan_", "hist_")


def declared(reason: str) -> bool:
    """Whether ``reason`` is one of :data:`REASONS`, of a family of :data:`FAMILIES`, or a
    decode error's name (``...Error``, :class:`protocol.errors.MessageError`'s subclasses)."""
    return reason in REASONS or reason.startswith(FAMILIES) or reason.endswith("Error")


class Rejections:
    """Refused inputs, counted per reason (see :func:`declared`) and logged one by one."""

    def __init__(self) -> None:
        self.by_reason: Counter[str] = Counter()

    def add(self, reason: str, detail: str = "") -> None:
        """Count one refused input and log why."""
        self.by_reason[reason] += 1
        log.info("rejected message (%s) %s", reason, detail)

    @property
    def total(self) -> int:
        return sum(self.by_reason.values())

    def as_dict(self) -> dict[str, int]:
        return dict(self.by_reason)


@dataclass
class AgentCounters:
    """The agent's whole tally (see the module docstring)."""

    link: LinkCounts = field(default_factory=LinkCounts)
    action: ActionCounts = field(default_factory=ActionCounts)
    streams: StreamCounts = field(default_factory=StreamCounts)
    acks: AckCounts = field(default_factory=AckCounts)
    fence: FenceCounts = field(default_factory=FenceCounts)
    bus: BusCounts = field(default_factory=BusCounts)
    intake: IntakeCounts = field(default_factory=IntakeCounts)
    history: HistoryCounts = field(default_factory=HistoryCounts)
    operator: OperatorCounts = field(default_factory=OperatorCounts)
    loop: LoopCounts = field(default_factory=LoopCounts)
    rejected: Rejections = field(default_factory=Rejections)

    def as_dict(self) -> dict[str, int]:
        """The flat ``counters`` of ``agent<I>.json`` (the rejections are not in it)."""
        out: dict[str, int] = {}
        for gf in dataclasses.fields(self):
            group = getattr(self, gf.name)
            if not dataclasses.is_dataclass(group):
                continue
            for f in dataclasses.fields(group):
                value = getattr(group, f.name)
                if isinstance(value, int):
                    out[f.name] = value
        for command, n in sorted(self.acks.refused.items()):
            out[f"refused_{command}"] = n
        return out
