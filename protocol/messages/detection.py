"""The detector input: :class:`DetectorReading`, one sensor reading for an agent.

The one way in for a real sensor (a camera pipeline, a radar tracker) and for the world
process's stand-in detector: published on ``detect/<uav>`` (:meth:`protocol.keys.KeySpace.
detect`) or handed to the agent core in-process. Its byte layout is in
:mod:`protocol.messages.codec` (type 9); its JSON Lines form, for the replay example, in
``examples/replay_detections.py``.

A reading says where the sensor looked (its *footprint*: grid cells, or a lat/lon polygon
whose inside cell centres are the footprint), when, how good it is (its ``p_d`` and
``p_f``) and what it saw: for each target seen, a position estimate, its uncertainty and a
likelihood ratio. Every footprint cell without a detection is a look that saw nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from protocol.errors import InvalidFieldError
from protocol.keys import UAV_ID_MAX
from protocol.messages.base import MessageBase, MsgType
from protocol.messages.fields import (
    U16_MAX,
    U64_MAX,
    bool_field,
    check_cells,
    f32_array,
    f32_field,
    int_array,
    int_field,
    read_only,
)
from protocol.utc import parse_utc

LAT_E7_MAX = 900_000_000
LON_E7_MAX = 1_800_000_000
#: most vertices of a footprint polygon
MAX_VERTICES = 256
#: largest 1-sigma position uncertainty of a detection, m
MAX_SIGMA_M = 1e6
#: largest likelihood ratio of a detection
MAX_LR = 1e12


def _latlon_e7(name: str, v: object) -> NDArray[np.int64]:
    a = int_array(name, v, (2,), -LON_E7_MAX, LON_E7_MAX)  # type: ignore[arg-type]
    if a.size and int(np.abs(a[:, 0]).max()) > LAT_E7_MAX:
        raise InvalidFieldError(f"{name} has a latitude beyond +-90 deg")
    return a


@dataclass(frozen=True, eq=False)
class DetectorReading(MessageBase):
    """Detector -> agent, key ``detect/<uav>``: one reading of sensor ``sensor_id`` on ``uav``.

    * ``time_us``: when the sensor looked, microseconds on the swarm's clock: simulated
      time since the clock's epoch, or, with ``utc``, Unix time in UTC (agents on
      ``--clock system`` take only these).
    * ``p_d``, ``p_f``: this reading's probability of detecting a target in a looked-at
      cell, and of a false alarm in an empty one (``0 < p_f < p_d < 1``). A footprint cell
      without a detection is a miss with likelihood ratio ``(1 - p_d) / (1 - p_f)``.
    * The footprint, exactly one of: ``cells`` (N, 2) grid cells ``(ix, iy)``, or
      ``polygon_e7`` (M, 2) lat/lon vertices in 1e-7 deg (3 <= M <= 256, not closed: the
      last vertex joins the first), whose cells with their centre inside are the footprint.
    * Detections, K of them: ``det_pos_e7`` (K, 2) the target's estimated lat/lon (1e-7
      deg), ``det_sigma_m`` (K,) the 1-sigma horizontal uncertainty of that estimate (m,
      > 0), ``det_lr`` (K,) the likelihood ratio of the detection, P(this detection | a
      target there) / P(this detection | no target) (> 0; ``p_d / p_f`` when the sensor
      has nothing better).
    """

    TYPE: ClassVar[MsgType] = MsgType.DETECTOR_READING
    uav: int
    sensor_id: int
    time_us: int
    p_d: float
    p_f: float
    det_pos_e7: NDArray[np.int64]
    det_sigma_m: NDArray[np.float32]
    det_lr: NDArray[np.float32]
    cells: NDArray[np.int64] | None = None
    polygon_e7: NDArray[np.int64] | None = None
    utc: bool = False

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "uav", int_field("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "sensor_id", int_field("sensor_id", self.sensor_id, 0, U16_MAX))
        s(self, "time_us", int_field("time_us", self.time_us, 0, U64_MAX))
        s(self, "utc", bool_field("utc", self.utc))
        p_d = f32_field("p_d", self.p_d, 0.0, 1.0)
        p_f = f32_field("p_f", self.p_f, 0.0, 1.0)
        if not 0.0 < p_f < p_d < 1.0:
            raise InvalidFieldError(f"need 0 < p_f < p_d < 1, got p_d={p_d}, p_f={p_f}")
        s(self, "p_d", p_d)
        s(self, "p_f", p_f)
        if (self.cells is None) == (self.polygon_e7 is None):
            raise InvalidFieldError("give exactly one footprint: cells or polygon_e7")
        if self.cells is not None:
            s(self, "cells", int_array("cells", self.cells, (2,), 0, U16_MAX))
        else:
            poly = _latlon_e7("polygon_e7", self.polygon_e7)
            if not 3 <= len(poly) <= MAX_VERTICES:
                raise InvalidFieldError(
                    f"polygon_e7 needs 3..{MAX_VERTICES} vertices, got {len(poly)}")
            s(self, "polygon_e7", poly)
        pos = _latlon_e7("det_pos_e7", self.det_pos_e7)
        s(self, "det_pos_e7", pos)
        k = len(pos)
        s(self, "det_sigma_m", f32_array("det_sigma_m", self.det_sigma_m, k, 0.0, MAX_SIGMA_M,
                                         lo_open=True))
        s(self, "det_lr", f32_array("det_lr", self.det_lr, k, 0.0, MAX_LR, lo_open=True))

    @property
    def n_detections(self) -> int:
        return int(self.det_pos_e7.shape[0])

    def check_area(self, shape: tuple[int, int]) -> None:
        if self.cells is not None:
            check_cells("cells", self.cells, shape)


def no_detections() -> dict[str, NDArray[np.generic]]:
    """The three detection arrays, empty (``DetectorReading(**no_detections(), ...)``)."""
    return {"det_pos_e7": read_only(np.zeros((0, 2), np.int64)),
            "det_sigma_m": read_only(np.zeros(0, np.float32)),
            "det_lr": read_only(np.zeros(0, np.float32))}


# --- the JSON form (one reading per line of a JSON Lines file) --------------------------------

#: the keys of a reading's JSON object (see :func:`reading_from_json`)
JSON_KEYS = frozenset({"uav", "sensor_id", "time_s", "utc", "p_d", "p_f", "cells", "polygon",
                       "detections"})
_DET_KEYS = frozenset({"lat", "lon", "sigma_m", "lr"})


def _e7(v: float) -> int:
    return int(round(float(v) * 1e7))


def reading_from_json(obj: object) -> DetectorReading:
    """A reading from its JSON object; raises :class:`InvalidFieldError` naming the key.

    ``{"uav": 0, "sensor_id": 1, "time_s": 250.0, "p_d": 0.9, "p_f": 0.05,
    "cells": [[3, 4], [4, 4]], "detections": [{"lat": -35.36, "lon": 149.17, "sigma_m": 50,
    "lr": 18}]}`` -- ``time_s`` is seconds on the swarm's simulated clock; give ``utc``
    (ISO 8601 with a zone, or Unix seconds) instead for agents on ``--clock system``.
    ``polygon`` (``[[lat, lon], ...]``, degrees) instead of ``cells``; ``detections`` may be
    empty or absent.
    """
    if not isinstance(obj, dict):
        raise InvalidFieldError(f"a reading is a JSON object, got {type(obj).__name__}")
    unknown = set(obj) - JSON_KEYS
    if unknown:
        raise InvalidFieldError(f"unknown keys {sorted(unknown)} (known: {sorted(JSON_KEYS)})")
    for k in ("uav", "p_d", "p_f"):
        if k not in obj:
            raise InvalidFieldError(f"missing {k!r}")
    if ("time_s" in obj) == ("utc" in obj):
        raise InvalidFieldError("give exactly one of 'time_s' (sim) and 'utc'")
    try:
        if "utc" in obj:
            t_s, utc = parse_utc(str(obj["utc"])), True
        else:
            t_s, utc = float(obj["time_s"]), False
    except (TypeError, ValueError) as exc:
        raise InvalidFieldError(f"time: {exc}") from None
    if not (t_s >= 0 and t_s < 2**63 / 1e6):
        raise InvalidFieldError(f"time {t_s!r} s is not a time >= 0")
    dets = obj.get("detections") or []
    if not isinstance(dets, list):
        raise InvalidFieldError("'detections' must be a list")
    pos, sig, lr = [], [], []
    for i, d in enumerate(dets):
        if not isinstance(d, dict) or set(d) != _DET_KEYS:
            raise InvalidFieldError(f"detections[{i}] needs exactly the keys {sorted(_DET_KEYS)}")
        try:
            pos.append([_e7(d["lat"]), _e7(d["lon"])])
        except (TypeError, ValueError, OverflowError):
            raise InvalidFieldError(f"detections[{i}]: lat/lon must be numbers") from None
        sig.append(d["sigma_m"])
        lr.append(d["lr"])
    poly = None
    if "polygon" in obj:
        try:
            poly = [[_e7(a), _e7(b)] for a, b in obj["polygon"]]
        except (TypeError, ValueError, OverflowError):
            raise InvalidFieldError("'polygon' must be [[lat, lon], ...] in degrees") from None
    try:
        return DetectorReading(
            uav=obj["uav"], sensor_id=obj.get("sensor_id", 0), time_us=int(round(t_s * 1e6)),
            utc=utc, p_d=obj["p_d"], p_f=obj["p_f"], cells=obj.get("cells"),
            polygon_e7=None if poly is None else np.asarray(poly, dtype=np.int64),
            det_pos_e7=np.asarray(pos, dtype=np.int64).reshape(-1, 2),
            det_sigma_m=np.asarray(sig, dtype=np.float64),
            det_lr=np.asarray(lr, dtype=np.float64))
    except (TypeError, ValueError) as exc:
        raise InvalidFieldError(str(exc)) from None
