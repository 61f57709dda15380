"""The detector input: readings turned into looks, and every refusal with its reason."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from autonomy.agent.detector import DetectorContext, convert, footprint_cells
from protocol import errors as E
from protocol.geodesy import AreaFrame
from protocol.messages import DetectorReading, no_detections

FRAME = AreaFrame(-35.3632621, 149.1652374, 584.0, 1000.0, (40, 40))
CTX = DetectorContext(uav=1, frame=FRAME, step_s=25.0, p_d=0.9, p_f=0.05)


def e7(lat: float, lon: float) -> list[int]:
    return [int(round(lat * 1e7)), int(round(lon * 1e7))]


def centre_e7(ix: int, iy: int) -> list[int]:
    lat, lon = FRAME.cell_to_latlon(np.int64(ix), np.int64(iy))
    return e7(float(lat), float(lon))


def reading(**kw) -> DetectorReading:
    base = dict(uav=1, sensor_id=0, time_us=100_000_000, p_d=0.9, p_f=0.05,
                cells=[[3, 4], [4, 4], [5, 4]], **no_detections())
    base.update(kw)
    return DetectorReading(**base)


def test_a_reading_of_the_sensor_model_is_the_model() -> None:
    r = reading(det_pos_e7=[centre_e7(4, 4)], det_sigma_m=[300.0], det_lr=[18.0])
    out, why = convert(r, CTX, now_s=100.0)
    assert why is None and out is not None
    assert out.step == 4 and out.looks.lr is None  # NaN ratios: the configured model
    assert out.looks.ix.tolist() == [3, 4, 5] and out.looks.detected.tolist() == [
        False, True, False]
    assert set(out.looks.step.tolist()) == {4} and set(out.looks.uav.tolist()) == {1}


def test_a_reading_with_its_own_confidence_carries_it() -> None:
    r = reading(p_d=0.7, p_f=0.01, det_pos_e7=[centre_e7(5, 4), centre_e7(5, 4)],
                det_sigma_m=[100.0, 50.0], det_lr=[40.0, 90.0])
    out, _ = convert(r, CTX, now_s=100.0)
    assert out is not None and out.looks.lr is not None
    miss = (1 - np.float32(0.7)) / (1 - np.float32(0.01))
    np.testing.assert_allclose(out.looks.lr, [miss, miss, 90.0], rtol=1e-6)


def test_a_polygon_footprint_is_the_cells_whose_centre_is_inside() -> None:
    # a square over cells (10..12, 20..21): corners on cell edges, inset by 1 m
    def corner(n: float, e: float) -> list[int]:
        lat, lon, _ = FRAME.ned_to_latlon(n, e)
        return e7(float(lat), float(lon))
    poly = [corner(20_001, 10_001), corner(20_001, 12_999), corner(21_999, 12_999),
            corner(21_999, 10_001)]
    cells = footprint_cells(reading(cells=None, polygon_e7=poly), FRAME)
    assert cells is not None
    assert sorted(map(tuple, cells.tolist())) == [(x, y) for x in (10, 11, 12) for y in (20, 21)]
    # half outside the area: clipped to it
    poly = [corner(-5_000, -5_000), corner(-5_000, 1_999), corner(1_999, 1_999),
            corner(1_999, -5_000)]
    cells = footprint_cells(reading(cells=None, polygon_e7=poly), FRAME)
    assert sorted(map(tuple, cells.tolist())) == [(0, 0), (0, 1), (1, 0), (1, 1)]


@pytest.mark.parametrize("change,now,reason", [
    (dict(uav=2), 100.0, "uav"),
    (dict(sensor_id=7), 100.0, "unknown_sensor"),
    (dict(utc=True), 100.0, "clock"),
    (dict(time_us=200_000_000), 100.0, "future"),
    (dict(cells=[[3, 4], [40, 4]]), 100.0, "out_of_area"),
    (dict(cells=None, polygon_e7=[e7(10.0, 10.0), e7(10.0, 10.1), e7(10.1, 10.0)]), 100.0,
     "out_of_area"),
    (dict(det_pos_e7=[centre_e7(9, 9)], det_sigma_m=[5.0], det_lr=[18.0]), 100.0,
     "detection_outside_footprint"),
    (dict(det_pos_e7=[e7(-36.5, 149.0)], det_sigma_m=[5.0], det_lr=[18.0]), 100.0,
     "out_of_area"),
])
def test_bad_readings_are_refused_with_their_reason(change, now, reason) -> None:
    ctx = dataclasses.replace(CTX, sensor_ids=frozenset({0, 1}))
    out, why = convert(reading(**change), ctx, now_s=now)
    assert out is None and why == reason


def test_utc_readings_for_a_system_clock_agent() -> None:
    start = 1_765_000_000.0
    ctx = dataclasses.replace(CTX, utc_start_s=start)
    r = reading(utc=True, time_us=int((start + 60.0) * 1e6))
    out, why = convert(r, ctx, now_s=61.0)
    assert why is None and out is not None and out.step == 2 and out.t_s == pytest.approx(60.0)
    assert convert(reading(utc=True, time_us=int((start - 5) * 1e6)), ctx, 61.0)[1] == (
        "before_start")
    assert convert(reading(), ctx, 61.0)[1] == "clock"  # a sim-time reading


def test_a_nan_reading_cannot_be_built() -> None:
    with pytest.raises(E.NonFiniteFieldError):
        reading(det_pos_e7=[centre_e7(4, 4)], det_sigma_m=[float("nan")], det_lr=[18.0])
