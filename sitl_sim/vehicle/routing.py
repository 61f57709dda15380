"""MAVLink routing between the vehicle's links, by ArduPilot's rules (``MAVLink_routing.cpp``).

ArduPilot forwards what one link receives to its other links, so a ground station on
SERIAL0 sees the companion computer's HEARTBEAT and STATUSTEXT, and a command a ground
station addresses to the companion computer reaches it. :class:`Router` is those rules,
over any link objects, told apart by identity (no sockets here):

* **learning**: every message received on a link teaches the route ``(sysid, compid) ->
  link``; the vehicle's own ``(sysid, compid)`` and sysid 0 are never learned;
* **active** links: a link is active once it sent any message but RADIO/RADIO_STATUS
  (``GCS_MAVLINK::packetReceived``'s ``mavlink_active``);
* **HEARTBEAT** goes to every other active link except the ones the sender is known on
  (``handle_heartbeat``: a link that never sent anything does not get it);
* **broadcast** (no target, or target system 0) goes to every link with a learned route,
  never back to the link it came on, and is also handled by the vehicle;
* **targeted** at a system (and component) learned on another link: forwarded there (a
  message for another system is forwarded to any component learned of that system);
  handled by the vehicle only when it is addressed to it or nothing forwarded it
  ("process locally if not forwarded and the system matches");
* RADIO, RADIO_STATUS and ADSB_VEHICLE are never forwarded; a message carrying the vehicle's own
  ``(sysid, compid)`` (a serial loop-back) is neither forwarded nor handled.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, Generic, TypeVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

_NO_FORWARD = frozenset({mavlink2.MAVLINK_MSG_ID_RADIO, mavlink2.MAVLINK_MSG_ID_RADIO_STATUS,
                         mavlink2.MAVLINK_MSG_ID_ADSB_VEHICLE})
#: messages that do not make a link active
_NOT_ACTIVATING = frozenset({mavlink2.MAVLINK_MSG_ID_RADIO, mavlink2.MAVLINK_MSG_ID_RADIO_STATUS})
#: routes kept (ArduPilot: MAVLINK_MAX_ROUTES = 20); the oldest goes first beyond this
MAX_ROUTES = 64
#: a link (the server's :class:`~sitl_sim.vehicle.links.Link`; anything in a test)
L = TypeVar("L")


def targets(msg: Any) -> tuple[int, int]:
    """``(target_system, target_component)`` of ``msg``, -1 where it has none (as
    ``MAVLink_routing::get_targets``)."""
    ts = getattr(msg, "target_system", -1)
    tc = getattr(msg, "target_component", -1)
    return (int(ts) if isinstance(ts, int) else -1, int(tc) if isinstance(tc, int) else -1)


class Router(Generic[L]):
    """The routing table of vehicle ``(sysid, compid)`` over links of type ``L`` (see the
    module docstring)."""

    def __init__(self, sysid: int, compid: int) -> None:
        self.sysid = sysid
        self.compid = compid
        self.routes: list[tuple[int, int, L]] = []  # (sysid, compid, link)
        self.active: list[L] = []  # the links that sent something (held: identity is safe)
        self.forwarded = 0

    def forget(self, link: L) -> None:
        """``link`` went away: drop its routes."""
        self.routes = [r for r in self.routes if r[2] is not link]
        self.active = [lk for lk in self.active if lk is not link]

    def is_active(self, link: L) -> bool:
        """``link`` has sent a message (ArduPilot's active channel)."""
        return any(lk is link for lk in self.active)

    def _learn(self, link: L, sysid: int, compid: int) -> None:
        if sysid == 0 or (sysid == self.sysid and compid == self.compid):
            return
        for r in self.routes:
            if r[0] == sysid and r[1] == compid and r[2] is link:
                return
        self.routes.append((sysid, compid, link))
        if len(self.routes) > MAX_ROUTES:
            del self.routes[0]

    def route(self, link: L, msg: Any, links: Iterable[L]) -> tuple[list[L], bool]:
        """``msg`` arrived on ``link``; ``links`` are all the vehicle's links now.

        Returns ``(forward_to, handle_locally)``: the links to send its bytes to unchanged,
        and whether the vehicle should act on it itself."""
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if src_sys == self.sysid and src_comp == self.compid:
            return [], False  # our own message looped back
        self._learn(link, src_sys, src_comp)
        mid = msg.get_msgId()
        links = list(links)
        if mid not in _NOT_ACTIVATING and not self.is_active(link):
            self.active = [lk for lk in self.active if any(lk is o for o in links)] + [link]
        if mid in _NO_FORWARD:
            return [], True
        if mid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            known = {id(r[2]) for r in self.routes if r[0] == src_sys and r[1] == src_comp}
            to_all = [lk for lk in links if lk is not link and id(lk) not in known
                      and self.is_active(lk)]
            self.forwarded += len(to_all)
            return to_all, True
        ts, tc = targets(msg)
        bcast_sys = ts in (0, -1)
        bcast_comp = tc in (0, -1)
        match_sys = bcast_sys or ts == self.sysid
        local = match_sys and (bcast_comp or tc == self.compid)
        if local and not bcast_sys and not bcast_comp:
            return [], True  # for us alone
        live = {id(lk) for lk in links}
        if any(id(r[2]) not in live for r in self.routes):
            self.routes = [r for r in self.routes if id(r[2]) in live]  # links gone
        out: list[L] = []
        for r_sys, r_comp, lk in self.routes:
            if lk is link or any(lk is o for o in out):
                continue
            if bcast_sys or (ts == r_sys and (bcast_comp or tc == r_comp or not match_sys)):
                out.append(lk)
        if not out and match_sys:
            local = True
        self.forwarded += len(out)
        return out, local
