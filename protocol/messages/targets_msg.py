"""Targets on the wire: :class:`TargetReport` (the swarm's confirmed targets, for
integrations) and :class:`TruthTargets` (a simulation's true targets, for the web view).

Every agent holds the same confirmed list (it is map state); each publishes it on
``targets/<uav>`` when a target is confirmed or its estimate moved, and once every few
seconds for a late joiner (a ground-station bridge, the web view, ``swarm status``).
Per target: its id, WGS-84 position (1e-7 deg) and 1-sigma (m), the posterior at
confirmation, the step it was confirmed and last seen, and the UAVs that saw it (a count
per target into one flat list). Byte layout: :mod:`protocol.messages.codec`, type 11.

``TruthTargets`` (type 12) is simulator-internal, like ``VehicleTruth``: the world publishes
the true positions on ``sim/targets`` once a step, and only viewers read it (an agent never
does: it would be cheating).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, TypedDict

import numpy as np
from numpy.typing import NDArray

from protocol.errors import InvalidFieldError
from protocol.keys import UAV_ID_MAX
from protocol.messages.base import MessageBase, MsgType
from protocol.messages.fields import U32_MAX, U64_MAX, f32_array, int_array, int_field

LAT_E7_MAX = 900_000_000
LON_E7_MAX = 1_800_000_000
#: most targets in one report
MAX_TARGETS = 4096


@dataclass(frozen=True, eq=False)
class TargetReport(MessageBase):
    """Agent -> all, key ``targets/<uav>``: the swarm's confirmed targets at ``step``.

    ``ids`` (N,); ``pos_e7`` (N, 2) lat/lon in 1e-7 deg; ``sigma_m`` (N,) 1-sigma position
    error; ``p`` (N,) posterior at confirmation in [0, 1]; ``confirmed_step`` and
    ``last_seen_step`` (N,); ``uav_count`` (N,) and ``uav_ids`` (sum of the counts,) the
    UAVs that saw each target, in target order.
    """

    TYPE: ClassVar[MsgType] = MsgType.TARGET_REPORT
    uav: int
    step: int
    sim_time_us: int
    ids: NDArray[np.int64]
    pos_e7: NDArray[np.int64]
    sigma_m: NDArray[np.float32]
    p: NDArray[np.float32]
    confirmed_step: NDArray[np.int64]
    last_seen_step: NDArray[np.int64]
    uav_count: NDArray[np.int64]
    uav_ids: NDArray[np.int64]

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "uav", int_field("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "step", int_field("step", self.step, 0, U32_MAX))
        s(self, "sim_time_us", int_field("sim_time_us", self.sim_time_us, 0, U64_MAX))
        ids = int_array("ids", self.ids, (), 0, U32_MAX)
        n = int(ids.size)
        if n > MAX_TARGETS:
            raise InvalidFieldError(f"at most {MAX_TARGETS} targets, got {n}")
        pos = int_array("pos_e7", self.pos_e7, (2,), -LON_E7_MAX, LON_E7_MAX)
        if pos.shape[0] != n:
            raise InvalidFieldError(f"pos_e7 has {pos.shape[0]} rows for {n} targets")
        if n and int(np.abs(pos[:, 0]).max()) > LAT_E7_MAX:
            raise InvalidFieldError("pos_e7 has a latitude beyond +-90 deg")
        s(self, "ids", ids)
        s(self, "pos_e7", pos)
        s(self, "sigma_m", f32_array("sigma_m", self.sigma_m, n, 0.0, 1e7))
        s(self, "p", f32_array("p", self.p, n, 0.0, 1.0))
        for name in ("confirmed_step", "last_seen_step"):
            a = int_array(name, getattr(self, name), (), 0, U32_MAX)
            if a.size != n:
                raise InvalidFieldError(f"{name} has {a.size} entries for {n} targets")
            s(self, name, a)
        cnt = int_array("uav_count", self.uav_count, (), 0, 255)
        if cnt.size != n:
            raise InvalidFieldError(f"uav_count has {cnt.size} entries for {n} targets")
        uids = int_array("uav_ids", self.uav_ids, (), 0, UAV_ID_MAX)
        if uids.size != int(cnt.sum()):
            raise InvalidFieldError(f"uav_ids has {uids.size} entries, the counts "
                                    f"{int(cnt.sum())}")
        s(self, "uav_count", cnt)
        s(self, "uav_ids", uids)

    def targets(self) -> list[TargetEntry]:
        """One entry per target (id, lat_deg, lon_deg, sigma_m, p, steps, uavs)."""
        out: list[TargetEntry] = []
        i = 0
        for k in range(int(self.ids.size)):
            c = int(self.uav_count[k])
            out.append({
                "id": int(self.ids[k]), "lat_deg": int(self.pos_e7[k, 0]) * 1e-7,
                "lon_deg": int(self.pos_e7[k, 1]) * 1e-7, "sigma_m": float(self.sigma_m[k]),
                "p": float(self.p[k]), "confirmed_step": int(self.confirmed_step[k]),
                "last_seen_step": int(self.last_seen_step[k]),
                "uavs": [int(u) for u in self.uav_ids[i:i + c]],
            })
            i += c
        return out


class TargetEntry(TypedDict):
    """One confirmed target of a :class:`TargetReport`, as plain data."""

    id: int
    lat_deg: float
    lon_deg: float
    sigma_m: float
    p: float
    confirmed_step: int
    last_seen_step: int
    uavs: list[int]


@dataclass(frozen=True, eq=False)
class TruthTargets(MessageBase):
    """World -> viewers ONLY, key ``sim/targets``: the true targets at ``step``,
    ``pos_e7`` (N, 2) lat/lon in 1e-7 deg."""

    TYPE: ClassVar[MsgType] = MsgType.TRUTH_TARGETS
    step: int
    sim_time_us: int
    pos_e7: NDArray[np.int64]

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "step", int_field("step", self.step, 0, U32_MAX))
        s(self, "sim_time_us", int_field("sim_time_us", self.sim_time_us, 0, U64_MAX))
        pos = int_array("pos_e7", self.pos_e7, (2,), -LON_E7_MAX, LON_E7_MAX)
        if pos.shape[0] > MAX_TARGETS:
            raise InvalidFieldError(f"at most {MAX_TARGETS} targets, got {pos.shape[0]}")
        if pos.size and int(np.abs(pos[:, 0]).max()) > LAT_E7_MAX:
            raise InvalidFieldError("pos_e7 has a latitude beyond +-90 deg")
        s(self, "pos_e7", pos)
