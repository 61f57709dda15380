"""Zenoh key expressions of swarm-search: the only place keys are built or parsed.

Every key lives under a mission namespace ``<root>/<mission>`` (default root
``swarm``, so ``swarm/<mission>``). Under it:

====================  ===============================  =======================================
key                   payload                          published by
====================  ===============================  =======================================
``detect/<uav>``      ``DetectorReading``              detector (or world) -> that UAV's agent
``readings/<uav>``    ``DetectorReading`` (queryable)  world -> that UAV's agent
``obs/<uav>``         ``CimDelta``                     agent -> peers
``plan/<uav>``        ``PlanMsg``                      agent -> peers
``state/<uav>``       ``AgentState``                   agent -> peers / launcher / GCS
``digest/<uav>``      ``MapDigest``                    agent -> launcher / peers
``alive/<uav>``       (liveliness token)               agent
``hist/<uav>``        ``ObsHistory`` (queryable)       agent -> asker
``area/<uav>``        ``SearchAreaMsg``                agent -> peers / ground tools
``targets/<uav>``     ``TargetReport``                 agent -> ground tools
``truth/<uav>``       ``VehicleTruth``                 vehicle simulator -> world
``clock``             ``ClockTick``                    clock master
``clock/hold/<uav>``  ``ClockHold``                    agent / vehicle (lockstep)
``sim/targets``       ``TruthTargets``                 world -> viewers
====================  ===============================  =======================================

``truth/<uav>`` and ``sim/targets`` are simulator-internal ground truth: **agents must never
subscribe to them** (an agent learns about the world only through its detector's
``detect/<uav>``).

``<uav>`` is the UAV id, a decimal integer ``0..65535`` without leading zeros (by
convention the vehicle instance number ``I``; its MAVLink sysid is ``I + 1``).
Subscribers use the wildcard forms from :meth:`KeySpace.wildcard` (``obs/*``) and
turn a received key back into ``(kind, uav)`` with :meth:`KeySpace.parse`, which
rejects keys from another namespace or of an unknown shape.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import StrEnum

from protocol.errors import KeyExprError

#: largest UAV id (ids are u16 on the wire)
UAV_ID_MAX = 65535

_CHUNK = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}")
_UAV = re.compile(r"0|[1-9][0-9]{0,4}")


class Kind(StrEnum):
    """What a key carries; the value is its path below the namespace."""

    OBS = "obs"
    PLAN = "plan"
    STATE = "state"
    DIGEST = "digest"
    ALIVE = "alive"
    TRUTH = "truth"
    CLOCK = "clock"
    CLOCK_HOLD = "clock/hold"
    DETECT = "detect"
    AREA = "area"
    TARGETS = "targets"
    SIM_TARGETS = "sim/targets"
    HIST = "hist"
    READINGS = "readings"


#: kinds whose key ends with a UAV id
PER_UAV = frozenset(k for k in Kind if k not in (Kind.CLOCK, Kind.SIM_TARGETS))
_BY_PATH = {k.value: k for k in PER_UAV}


def check_uav(uav: object) -> int:
    """Return ``uav`` as an int if it is a valid UAV id, else raise :class:`KeyExprError`."""
    if isinstance(uav, bool) or not isinstance(uav, int):
        raise KeyExprError(f"UAV id must be an integer, got {uav!r}")
    if not 0 <= uav <= UAV_ID_MAX:
        raise KeyExprError(f"UAV id {uav} is not in 0..{UAV_ID_MAX}")
    return int(uav)


def check_mission(mission: object) -> str:
    """Return ``mission`` if it is a valid mission name, else raise :class:`KeyExprError`.

    A mission name is 1-64 characters of ``A-Z a-z 0-9 _ . -`` starting with a letter
    or digit (so it can never be a Zenoh wildcard or verbatim chunk).
    """
    if not isinstance(mission, str) or not _CHUNK.fullmatch(mission):
        raise KeyExprError(
            f"mission name {mission!r} is invalid: use 1-64 of A-Z a-z 0-9 _ . -, "
            "starting with a letter or digit"
        )
    return mission


def _check_root(root: object) -> str:
    if not isinstance(root, str) or not root:
        raise KeyExprError(f"key root {root!r} must be a non-empty string")
    for chunk in root.split("/"):
        if not _CHUNK.fullmatch(chunk):
            raise KeyExprError(f"key root {root!r} has an invalid chunk {chunk!r}")
    return root


@dataclass(frozen=True)
class ParsedKey:
    """A received key turned back into what it carries; ``uav`` is None for ``clock``."""

    kind: Kind
    uav: int | None


@dataclass(frozen=True)
class KeySpace:
    """The key expressions of one mission: ``KeySpace("m1").obs(2) == "swarm/m1/obs/2"``."""

    mission: str = "default"
    root: str = "swarm"

    def __post_init__(self) -> None:
        check_mission(self.mission)
        _check_root(self.root)

    @property
    def prefix(self) -> str:
        """The namespace, ``<root>/<mission>``."""
        return f"{self.root}/{self.mission}"

    def key(self, kind: Kind, uav: int | None = None) -> str:
        """The key of ``kind`` for ``uav`` (``uav`` must be None exactly for ``clock`` and
        ``sim/targets``)."""
        kind = Kind(kind)
        if kind not in PER_UAV:
            if uav is not None:
                raise KeyExprError(f"the {kind.value} key has no UAV id")
            return f"{self.prefix}/{kind.value}"
        return f"{self.prefix}/{kind.value}/{check_uav(uav)}"

    def wildcard(self, kind: Kind) -> str:
        """Subscriber key expression matching ``kind`` for every UAV (``.../obs/*``)."""
        kind = Kind(kind)
        if kind not in PER_UAV:
            return f"{self.prefix}/{kind.value}"
        return f"{self.prefix}/{kind.value}/*"

    def everything(self) -> str:
        """Key expression matching every key of the mission (for recorders)."""
        return f"{self.prefix}/**"

    def obs(self, uav: int) -> str:
        """``uav``'s own observations shared with peers (its CIM delta)."""
        return self.key(Kind.OBS, uav)

    def plan(self, uav: int) -> str:
        """``uav``'s current plan."""
        return self.key(Kind.PLAN, uav)

    def state(self, uav: int) -> str:
        """``uav``'s agent state."""
        return self.key(Kind.STATE, uav)

    def digest(self, uav: int) -> str:
        """``uav``'s map digest."""
        return self.key(Kind.DIGEST, uav)

    def alive(self, uav: int) -> str:
        """``uav``'s liveliness token."""
        return self.key(Kind.ALIVE, uav)

    def truth(self, uav: int) -> str:
        """Simulated vehicle ``uav``'s true pose (simulator-internal; not for agents)."""
        return self.key(Kind.TRUTH, uav)

    def detect(self, uav: int) -> str:
        """Detector readings (:class:`protocol.messages.DetectorReading`) for ``uav``'s agent."""
        return self.key(Kind.DETECT, uav)

    def area(self, uav: int) -> str:
        """The search area ``uav``'s agent announces (``SearchAreaMsg``)."""
        return self.key(Kind.AREA, uav)

    def targets(self, uav: int) -> str:
        """The confirmed targets ``uav``'s agent reports (``TargetReport``)."""
        return self.key(Kind.TARGETS, uav)

    def hist(self, uav: int) -> str:
        """``uav``'s agent's queryable of the observation history (``ObsHistory``)."""
        return self.key(Kind.HIST, uav)

    def readings(self, uav: int) -> str:
        """The world's queryable of ``uav``'s recent readings (a lost one asked again)."""
        return self.key(Kind.READINGS, uav)

    def sim_targets(self) -> str:
        """A simulation's true targets (``TruthTargets``; viewers only, never agents)."""
        return self.key(Kind.SIM_TARGETS)

    def clock(self) -> str:
        """The shared simulation clock ticks."""
        return self.key(Kind.CLOCK)

    def clock_hold(self, uav: int) -> str:
        """``uav``'s lockstep hold on the shared clock."""
        return self.key(Kind.CLOCK_HOLD, uav)

    def parse(self, key: object) -> ParsedKey:
        """A received key -> :class:`ParsedKey`; raise :class:`KeyExprError` if foreign.

        Only concrete keys of this namespace are accepted (no wildcards, no extra or
        missing chunks, canonical UAV ids).
        """
        k = str(key) if not isinstance(key, str) else key  # zenoh.KeyExpr -> str
        head = self.prefix + "/"
        if not k.startswith(head):
            raise KeyExprError(f"key {k!r} is not under {self.prefix!r}")
        rest = k[len(head) :]
        if rest == "clock":
            return ParsedKey(Kind.CLOCK, None)
        if rest == Kind.SIM_TARGETS.value:
            return ParsedKey(Kind.SIM_TARGETS, None)
        path, sep, uav_s = rest.rpartition("/")
        kind = _BY_PATH.get(path) if sep else None
        if kind is None:
            raise KeyExprError(f"key {k!r} is not a known swarm-search key")
        if not _UAV.fullmatch(uav_s) or int(uav_s) > UAV_ID_MAX:
            raise KeyExprError(f"key {k!r} has an invalid UAV id {uav_s!r}")
        return ParsedKey(kind, int(uav_s))


#: longest step range one history query may ask for
HIST_MAX_STEPS = 1 << 24


def hist_parameters(start: int, stop: int) -> str:
    """The query parameters asking a ``hist/<uav>`` queryable for steps ``[start, stop)``."""
    return f"from={int(start)};to={int(stop)}"


def hist_params(params: object) -> tuple[int, int]:
    """``from=A;to=B`` (a query's parameters) -> ``(A, B)``; raise :class:`KeyExprError` on
    anything else (missing, non-decimal, reversed, or a range over ``HIST_MAX_STEPS``)."""
    text = str(params)
    vals: dict[str, int] = {}
    for part in filter(None, text.split(";")):
        name, sep, v = part.partition("=")
        if not sep or name not in ("from", "to") or name in vals or not v.isdecimal() \
                or len(v) > 10:
            raise KeyExprError(f"history query parameters {text!r}: expected from=A;to=B")
        vals[name] = int(v)
    if set(vals) != {"from", "to"}:
        raise KeyExprError(f"history query parameters {text!r}: expected from=A;to=B")
    a, b = vals["from"], vals["to"]
    if b < a or b - a > HIST_MAX_STEPS:
        raise KeyExprError(f"history query range [{a}, {b}) is reversed or too long")
    return a, b
