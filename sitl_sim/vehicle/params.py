"""The simulated vehicle's parameter table (what PARAM_REQUEST_LIST/READ/SET see).

A small, real set: every parameter here changes what the vehicle does (except
``SYSID_THISMAV``, which, as on ArduPilot, takes effect at the next start). Values are
ArduPilot's names and units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2


@dataclass
class Param:
    """One parameter: name (<= 16 chars), value, MAV_PARAM_TYPE, valid range, meaning."""

    name: str
    value: float
    ptype: int
    lo: float
    hi: float
    meaning: str
    reboot: bool = False


class ParamTable:
    """Ordered parameter table with range-checked sets."""

    def __init__(self, params: list[Param]) -> None:
        self._list = list(params)
        self._by_name = {p.name: p for p in self._list}
        self.ids = [p.name.encode("ascii") for p in self._list]

    def __len__(self) -> int:
        return len(self._list)

    def __getitem__(self, name: str) -> float:
        return self._by_name[name].value

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def names(self) -> list[str]:
        return [p.name for p in self._list]

    def index(self, name: str) -> int:
        return self._list.index(self._by_name[name])

    def at(self, i: int) -> Param | None:
        return self._list[i] if 0 <= i < len(self._list) else None

    def get(self, name: str) -> Param | None:
        return self._by_name.get(name)

    def set(self, name: str, value: float) -> str:
        """Set ``name``; returns "" on success or the reason it was refused."""
        p = self._by_name.get(name)
        if p is None:
            return f"unknown parameter {name}"
        if not math.isfinite(value):
            return f"{name}: {value} is not finite"
        if p.ptype != mavlink2.MAV_PARAM_TYPE_REAL32:
            value = float(round(value))
        if not (p.lo <= value <= p.hi):
            return f"{name}: {value:g} out of range [{p.lo:g}, {p.hi:g}]"
        p.value = float(value)
        return ""


INT = mavlink2.MAV_PARAM_TYPE_INT32
INT16 = mavlink2.MAV_PARAM_TYPE_INT16
FLOAT = mavlink2.MAV_PARAM_TYPE_REAL32
