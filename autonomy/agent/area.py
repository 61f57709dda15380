"""The search area from a ground station: checked, given an agreed step, announced, applied.

:class:`AreaKeeper` is pure (no sockets, no clock reads). Its inputs:

* :meth:`AreaKeeper.from_vehicle`: the geofence the agent downloaded from its own vehicle
  (a GCS uploaded it there; :mod:`autonomy.agent.fence`). The area is checked
  (:meth:`protocol.area.SearchArea.check`: self-intersecting, off the map, no cells left;
  a refusal keeps the old area and says why, for a STATUSTEXT), given the step at which
  every map takes it on, scheduled in the agent's own merge, and returned as the
  :class:`~protocol.messages.SearchAreaMsg` to announce on ``area/<I>``.
* :meth:`AreaKeeper.from_peer`: another agent's announcement, checked the same way and
  scheduled at the step it names.

**The agreed step** ``A = g + window_steps + 2 + transit``: ``g`` is the announcer's step,
``window_steps + 2`` lets the announcement reach every peer before any of them finalizes
step ``A`` (the merge refuses an area for a finalized step), and ``transit`` is the most
moves any UAV (this one's target cell, the peers' latest plans) needs to get into the new
area's viability kernel. Until ``A`` the UAVs already plan into the area (the merge's
working map carries it as ``plan_mask``), so from ``A`` on every decision point is inside;
from ``A`` every map is kept to it, bit for bit the same on every agent.

Two announcements: the one with the larger key ``(sim_time_us, uav, area_id)`` wins if it
takes effect at the same step or earlier (:meth:`autonomy.core.merge.MergedCIM.schedule_area`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from autonomy.core.area import transit_steps
from autonomy.core.merge import MergedCIM
from protocol.area import SearchArea, from_fence_items
from protocol.errors import ConfigError
from protocol.geodesy import AreaFrame
from protocol.messages import SearchAreaMsg
from protocol.mission import decision_step


@dataclass
class AreaKeeper:
    """One agent's search areas over its ``merge`` (see the module docstring)."""

    uav: int
    frame: AreaFrame
    merge: MergedCIM
    window_steps: int
    #: every area accepted (dicts for the agent's report), in order
    history: list[dict[str, Any]] = field(default_factory=list)
    #: refusals by reason
    refused: dict[str, int] = field(default_factory=dict)

    def _mask(self, area: SearchArea | None) -> tuple[NDArray[np.bool_] | None, str]:
        if area is None:
            return None, ""
        why, mask = area.checked_mask(self.frame)
        return mask, why

    def _refuse(self, why: str) -> str:
        key = why.split(":")[0]
        self.refused[key] = self.refused.get(key, 0) + 1
        return why

    def from_vehicle(self, area: SearchArea | None, area_id: int, now_s: float,
                     states: list[tuple[int, int, int]]) -> tuple[SearchAreaMsg | None, str]:
        """The vehicle's new fence ``area`` (None: cleared) with its plan id: the message to
        announce, or None and why it was refused. ``states`` are the UAVs' (ix, iy,
        heading) now (own target, peers' plans)."""
        mask, why = self._mask(area)
        if why:
            return None, self._refuse(why)
        g = max(0, decision_step(now_s, self.merge.step_s))
        lead = 0 if mask is None else transit_steps(self.frame.shape, mask, states)
        step = g + self.window_steps + 2 + lead
        msg = SearchAreaMsg.of(self.uav, area_id, step, int(max(now_s, 0.0) * 1e6), area)
        why = self._schedule(msg, mask)
        return (None, why) if why else (msg, "")

    def from_fence(self, fence_id: int, items: list[tuple[int, float, float, float]],
                   now_s: float, states: list[tuple[int, int, int]]
                   ) -> tuple[SearchAreaMsg | None, str]:
        """:meth:`from_vehicle` for a downloaded fence (its items; none: cleared)."""
        if not items:
            return self.from_vehicle(None, fence_id, now_s, states)
        try:
            area = from_fence_items(items)
        except ConfigError as exc:
            return None, self._refuse(str(exc))
        if not area.zones:
            return None, self._refuse("the fence has no polygon or circle")
        return self.from_vehicle(area, fence_id, now_s, states)

    def from_peer(self, msg: SearchAreaMsg) -> str | None:
        """A peer's announcement: None if scheduled (or already held), else why not."""
        mask, why = self._mask(msg.to_area())
        if why:
            return self._refuse(why)
        return self._schedule(msg, mask) or None

    def _schedule(self, msg: SearchAreaMsg, mask: NDArray[np.bool_] | None) -> str:
        key = (int(msg.sim_time_us), int(msg.uav), int(msg.area_id))
        why = self.merge.schedule_area(int(msg.effective_step), mask, key)
        if why:
            return self._refuse(why)
        if not any(h["key"] == list(key) for h in self.history):
            self.history.append({
                "key": list(key), "from_uav": int(msg.uav), "area_id": int(msg.area_id),
                "effective_step": int(msg.effective_step), "clear": bool(msg.clear),
                "cells": None if mask is None else int(mask.sum()),
                "geojson": None if msg.clear else msg.to_area().to_geojson(),  # type: ignore[union-attr]
            })
        return ""
