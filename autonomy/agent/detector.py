"""The agent's detector input: a :class:`protocol.messages.DetectorReading` checked and
turned into the looks its map folds. Pure (no sockets, no clock: the time is an argument).

A reading is refused whole, with one reason (the agent counts it as
``detect_<reason>`` and logs it), when

* ``uav``: it is for another UAV;
* ``unknown_sensor``: its ``sensor_id`` is not one of the agent's ``sensor_ids``;
* ``clock``: its time is UTC and the agent's clock is not ``system``, or the other way
  round (a sim-time reading means nothing to a real-time agent);
* ``before_start`` / ``future``: it was taken before the mission started, or more than
  ``future_s`` after the agent's now;
* ``out_of_area``: an explicit footprint cell or a detection lies outside the area, or a
  footprint polygon covers no cell centre of it;
* ``detection_outside_footprint``: a detection falls in a cell the footprint does not
  cover (the reading contradicts itself);
* ``nan``: a field is NaN or infinite (raised when the message is built or decoded, see
  :class:`protocol.errors.NonFiniteFieldError`; counted by the caller).

An accepted reading becomes one look per footprint cell at the step of its time
(:func:`protocol.mission.decision_step`): detected where a detection falls, with the
largest likelihood ratio of the detections in that cell, else a miss with the reading's
``(1 - p_d) / (1 - p_f)``. A reading that states exactly the configured sensor model
(``p_d``, ``p_f`` and every detection's ratio ``p_d / p_f`` equal to the configuration's,
as float32 on the wire) gives NaN ratios, "the sensor model": the map then folds it with
the configured constants, bit for bit as before the detector input existed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autonomy.core.observations import Observations
from protocol.errors import GeodesyError
from protocol.geodesy import AreaFrame
from protocol.messages import DetectorReading
from protocol.mission import decision_step

#: reasons a reading is refused (``detect_<reason>`` in the agent's counters)
REJECT_REASONS = ("uav", "unknown_sensor", "clock", "before_start", "future", "out_of_area",
                  "detection_outside_footprint", "nan")


@dataclass(frozen=True)
class DetectorContext:
    """What the conversion needs to know about the agent.

    ``sensor_ids``: accepted sensors (None: any); ``utc_start_s``: the mission start (Unix
    s) when the agent runs on ``--clock system``, else None (sim time); ``future_s``: how
    far ahead of the agent's clock a reading may be stamped (s; clocks differ a little);
    ``p_d``, ``p_f``: the configured sensor model.
    """

    uav: int
    frame: AreaFrame
    step_s: float
    p_d: float
    p_f: float
    sensor_ids: frozenset[int] | None = None
    utc_start_s: float | None = None
    future_s: float = 2.0


@dataclass(frozen=True)
class Converted:
    """An accepted reading: its looks, its step and its footprint cells (K, 2)."""

    looks: Observations
    step: int
    t_s: float
    cells: NDArray[np.int64]


def _f32(x: float) -> float:
    return float(np.float32(x))


def footprint_cells(reading: DetectorReading, frame: AreaFrame) -> NDArray[np.int64] | None:
    """The footprint's cells (K, 2) in the area, sorted, unique; None when an explicit
    cell lies outside it or a polygon covers none of its cell centres."""
    nx, ny = frame.shape
    if reading.cells is not None:
        c = np.asarray(reading.cells, dtype=np.int64).reshape(-1, 2)
        if c.size and (int(c[:, 0].max()) >= nx or int(c[:, 1].max()) >= ny):
            return None
        return np.unique(c, axis=0)
    poly = np.asarray(reading.polygon_e7, dtype=np.float64) * 1e-7
    try:
        vn, ve, _ = frame.latlon_to_ned(poly[:, 0], poly[:, 1])
    except GeodesyError:
        return None
    vn, ve = np.atleast_1d(vn), np.atleast_1d(ve)
    # candidate cells: the polygon's bounding box, clipped to the area
    cell_m = frame.cell_m
    x0 = max(int(np.floor(ve.min() / cell_m)), 0)
    x1 = min(int(np.floor(ve.max() / cell_m)), nx - 1)
    y0 = max(int(np.floor(vn.min() / cell_m)), 0)
    y1 = min(int(np.floor(vn.max() / cell_m)), ny - 1)
    if x0 > x1 or y0 > y1:
        return None
    ix, iy = np.meshgrid(np.arange(x0, x1 + 1), np.arange(y0, y1 + 1), indexing="ij")
    pe, pn = (ix.ravel() + 0.5) * cell_m, (iy.ravel() + 0.5) * cell_m
    inside = _in_polygon(pe, pn, ve, vn)
    if not inside.any():
        return None
    return np.stack([ix.ravel()[inside], iy.ravel()[inside]], axis=1).astype(np.int64)


def _in_polygon(x: NDArray[np.float64], y: NDArray[np.float64], vx: NDArray[np.float64],
                vy: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Even-odd rule: points (P,) inside the polygon of vertices (M,) (closed implicitly)."""
    inside = np.zeros(x.shape, dtype=bool)
    m = len(vx)
    for i in range(m):
        xa, ya, xb, yb = vx[i], vy[i], vx[(i + 1) % m], vy[(i + 1) % m]
        crosses = (ya > y) != (yb > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = xa + (y - ya) * (xb - xa) / (yb - ya)
        inside ^= crosses & (x < xc)
    return inside


def convert(reading: DetectorReading, ctx: DetectorContext,
            now_s: float) -> tuple[Converted | None, str | None]:
    """``(Converted, None)`` for an accepted reading, ``(None, reason)`` for a refused one
    (reasons in the module docstring); ``now_s`` is the agent's clock."""
    if reading.uav != ctx.uav:
        return None, "uav"
    if ctx.sensor_ids is not None and reading.sensor_id not in ctx.sensor_ids:
        return None, "unknown_sensor"
    if reading.utc != (ctx.utc_start_s is not None):
        return None, "clock"
    t_s = reading.time_us * 1e-6 - (ctx.utc_start_s or 0.0)
    if t_s < 0:
        return None, "before_start"
    if t_s > now_s + ctx.future_s:
        return None, "future"
    cells = footprint_cells(reading, ctx.frame)
    if cells is None:
        return None, "out_of_area"
    nx, ny = ctx.frame.shape
    flat = cells[:, 0] * ny + cells[:, 1]
    lr = np.full(len(cells), np.nan)
    det = np.zeros(len(cells), dtype=bool)
    model = (reading.p_d == _f32(ctx.p_d) and reading.p_f == _f32(ctx.p_f))
    if reading.n_detections:
        pos = np.asarray(reading.det_pos_e7, dtype=np.float64) * 1e-7
        try:
            dx, dy = ctx.frame.latlon_to_cell(pos[:, 0], pos[:, 1])
        except GeodesyError:
            return None, "out_of_area"
        dflat = np.atleast_1d(dx) * ny + np.atleast_1d(dy)
        where = np.searchsorted(flat, dflat)  # cells are sorted by (ix, iy) = by flat
        hit = (where < len(flat)) & (flat[np.minimum(where, len(flat) - 1)] == dflat)
        if not hit.all():
            return None, "detection_outside_footprint"
        ratios = np.asarray(reading.det_lr, dtype=np.float64)
        model = model and bool(np.all(ratios == _f32(ctx.p_d / ctx.p_f)))
        for w, r in zip(where.tolist(), ratios.tolist(), strict=True):
            det[w] = True
            lr[w] = r if np.isnan(lr[w]) else max(lr[w], r)
    if not model:
        miss = (1.0 - reading.p_d) / (1.0 - reading.p_f)
        lr = np.where(det, lr, miss)
    step = decision_step(t_s, ctx.step_s)
    k = len(cells)
    looks = Observations(np.full(k, step, dtype=np.int64), np.full(k, ctx.uav, dtype=np.int64),
                         cells[:, 0].copy(), cells[:, 1].copy(), det,
                         lr=None if model else lr)
    return Converted(looks, step, t_s, cells), None
