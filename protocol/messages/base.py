"""The message base: type codes, the enums messages carry, and the common behaviour.

Every message class (:mod:`protocol.messages.schema`, :mod:`protocol.messages.detection`)
derives from :class:`MessageBase` and has a :class:`MsgType` code.
"""

from __future__ import annotations

import dataclasses
from enum import IntEnum
from typing import ClassVar

import numpy as np


class MsgType(IntEnum):
    """Message type codes of the header (code 1 is not assigned)."""

    CIM_DELTA = 2
    PLAN = 3
    AGENT_STATE = 4
    MAP_DIGEST = 5
    CLOCK_TICK = 6
    CLOCK_HOLD = 7
    VEHICLE_TRUTH = 8
    DETECTOR_READING = 9
    SEARCH_AREA = 10
    TARGET_REPORT = 11
    TRUTH_TARGETS = 12
    OBS_HISTORY = 13
    ZIPPED = 14


class AgentStatus(IntEnum):
    """What an agent is doing (``AgentState.status``)."""

    STARTING = 0  #: process up, vehicle link not yet established
    WAITING = 1  #: linked, waiting for armed + GUIDED to start searching
    SEARCHING = 2  #: commanding the vehicle
    PAUSED = 3  #: a pilot/GCS switched the vehicle out of GUIDED; not commanding
    NO_LINK = 4  #: vehicle link lost; reconnecting, not commanding
    DONE = 5  #: mission finished
    FAILED = 6  #: stopped on an error


class HoldReason(IntEnum):
    """Why a clock hold is taken (``ClockHold.reason``)."""

    NONE = 0  #: no particular reason (e.g. on release)
    DECISION = 1  #: at a decision point, waiting for the next setpoint (lockstep)
    STARTUP = 2  #: process starting, not ready for time to run
    SHUTDOWN = 3  #: process stopping
    OPERATOR = 4  #: paused by an operator


class MessageBase:
    """Common behaviour: array-aware equality and the area check."""

    TYPE: ClassVar[MsgType]

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if a is None or b is None or a.shape != b.shape:
                    return False
                # NaN entries (a CimDelta's "sensor model" likelihood ratios) are equal
                if not np.array_equal(a, b, equal_nan=a.dtype.kind == "f" == b.dtype.kind):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]

    def check_area(self, shape: tuple[int, int]) -> None:
        """Raise :class:`OutOfAreaCellError` if a cell lies outside grid ``shape``."""
