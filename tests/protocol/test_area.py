"""The operator's search area: GeoJSON and fence items in, checks, and the cell mask."""

from __future__ import annotations

import json

import numpy as np
import pytest

from protocol.area import (
    FENCE_CIRCLE_OUT,
    FENCE_POLY_IN,
    SearchArea,
    Zone,
    from_fence_items,
    from_geojson,
    load_geojson,
)
from protocol.errors import ConfigError
from protocol.mission import load_scenario

FRAME = load_scenario("small").area_frame()


def _latlon(ix: float, iy: float) -> tuple[float, float]:
    """A point at cell coordinates (corners at integers)."""
    n, e = iy * FRAME.cell_m, ix * FRAME.cell_m
    lat, lon, _ = FRAME.ned_to_latlon(n, e, 0.0)
    return float(lat), float(lon)


def _rect(x0: float, y0: float, x1: float, y1: float, include: bool = True) -> Zone:
    return Zone(include, (_latlon(x0, y0), _latlon(x1, y0), _latlon(x1, y1), _latlon(x0, y1)))


def test_western_half_is_the_cells_whose_centres_are_inside() -> None:
    nx, ny = FRAME.shape
    area = SearchArea((_rect(-0.5, -0.5, nx / 2, ny + 0.5),))
    mask = area.cell_mask(FRAME)
    assert mask[: nx // 2].all() and not mask[nx // 2:].any()


def test_no_fly_zones_are_cut_out_and_inclusions_intersect() -> None:
    nx, ny = FRAME.shape
    hole = _rect(1, 1, 3, 3, include=False)
    area = SearchArea((_rect(-1, -1, nx + 1, ny + 1), hole))
    mask = area.cell_mask(FRAME)
    assert not mask[1:3, 1:3].any() and mask.sum() == nx * ny - 4
    # two inclusion zones: a cell must be inside both (ArduPilot's rule)
    two = SearchArea((_rect(-1, -1, 4, ny + 1), _rect(2, -1, nx + 1, ny + 1)))
    m2 = two.cell_mask(FRAME)
    assert m2[2:4].all() and m2.sum() == 2 * ny
    # a circle no-fly zone of 1.2 cells round the centre of cell (5, 5)
    lat, lon = _latlon(5.5, 5.5)
    circ = SearchArea((Zone(False, centre=(lat, lon), radius_m=1.2 * FRAME.cell_m),))
    m3 = circ.cell_mask(FRAME)
    assert not m3[4:7, 5].any() and not m3[5, 4:7].any() and m3[4, 4]


@pytest.mark.parametrize(("zone", "why"), [
    (Zone(True, (_latlon(1, 1), _latlon(1, 1), _latlon(1, 1 + 1e-9))), "fewer than 3 vertices"),
    (Zone(True, ((10.0, 0.0), (10.0, 1.0), (11.0, 0.0))), "too far from the map"),
    (Zone(True, ((float("nan"), 0.0), (1.0, 1.0), (2.0, 0.0))), "not a number"),
    (Zone(True, ((95.0, 0.0), (1.0, 1.0), (2.0, 0.0))), "not a latitude"),
    (Zone(False, centre=(0.0, 0.0), radius_m=-1.0), "circle radius"),
])
def test_bad_zones_are_refused_with_the_reason(zone: Zone, why: str) -> None:
    assert why in SearchArea((zone,)).check(FRAME)
    with pytest.raises(ConfigError, match="search area refused"):
        SearchArea((zone,)).cell_mask(FRAME)


def test_self_intersecting_outside_and_empty_areas_are_refused() -> None:
    bow = Zone(True, (_latlon(0, 0), _latlon(4, 4), _latlon(4, 0), _latlon(0, 4)))
    assert "crosses itself" in SearchArea((bow,)).check(FRAME)
    nx, ny = FRAME.shape
    away = _rect(nx + 5, ny + 5, nx + 9, ny + 9)
    assert "covers no cell" in SearchArea((away,)).check(FRAME)
    everything_excluded = SearchArea((_rect(-1, -1, nx + 1, ny + 1, include=False),))
    assert "no cell" in everything_excluded.check(FRAME)


def test_geojson_round_trip_holes_and_circles(tmp_path) -> None:  # noqa: ANN001
    nx, ny = FRAME.shape
    lat, lon = _latlon(5.5, 5.5)
    area = SearchArea((_rect(-1, -1, nx / 2, ny + 1), _rect(1, 1, 3, 3, include=False),
                       Zone(False, centre=(lat, lon), radius_m=300.0)))
    gj = area.to_geojson()
    back = from_geojson(gj)
    np.testing.assert_array_equal(back.cell_mask(FRAME), area.cell_mask(FRAME))
    # a Polygon with a hole: the hole is a no-fly zone
    outer = [[p[1], p[0]] for p in area.zones[0].vertices]
    inner = [[p[1], p[0]] for p in area.zones[1].vertices]
    poly = {"type": "Polygon", "coordinates": [outer + [outer[0]], inner + [inner[0]]]}
    holed = from_geojson(poly)
    assert [z.include for z in holed.zones] == [True, False]
    f = tmp_path / "area.geojson"
    f.write_text('{"type": "Feature", "geometry": {"type": "LineString", "coordinates": []}}')
    with pytest.raises(ConfigError, match="LineString"):
        load_geojson(f)
    with pytest.raises(ConfigError, match="cannot read"):
        load_geojson(tmp_path / "missing.geojson")


def test_fence_items_become_zones() -> None:
    pts = [_latlon(0, 0), _latlon(3, 0), _latlon(3, 3), _latlon(0, 3)]
    items = [(FENCE_POLY_IN, 4.0, la, lo) for la, lo in pts]
    items.append((FENCE_CIRCLE_OUT, 250.0, *_latlon(1.5, 1.5)))
    area = from_fence_items(items)
    assert [z.include for z in area.zones] == [True, False]
    assert area.zones[1].radius_m == 250.0
    with pytest.raises(ConfigError, match="cut short"):
        from_fence_items(items[:2])


def test_a_malformed_area_message_is_refused_naming_the_field() -> None:
    import numpy as np

    from protocol.errors import InvalidFieldError
    from protocol.messages.area_msg import SearchAreaMsg

    good = dict(uav=1, area_id=3, effective_step=40, sim_time_us=0, clear=False,
                zone_kind=[0], zone_len=[3], radius_m=[0.0],
                points_e7=[[-353_000_000, 1_491_000_000], [-353_000_000, 1_492_000_000],
                           [-352_000_000, 1_492_000_000]])
    SearchAreaMsg(**good)
    for field, bad, why in (("zone_kind", [7], "zone_kind"), ("zone_len", [2], "at least 3"),
                            ("points_e7", np.zeros((2, 2), int), "points"),
                            ("radius_m", [float("nan")], "radius_m"),
                            ("clear", True, "carries no zones")):
        with pytest.raises(InvalidFieldError, match=why):
            SearchAreaMsg(**{**good, field: bad})


def test_swarm_sitl_refuses_a_bad_area_file_before_starting_anything(tmp_path, capsys) -> None:  # noqa: ANN001
    from autonomy.cli import main

    bad = tmp_path / "bow.geojson"
    ring = [[149.17, -35.36], [149.2, -35.33], [149.2, -35.36], [149.17, -35.33], [149.17, -35.36]]
    bad.write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    rc = main(["sitl", "--scenario", "small", "--area", str(bad), "--out", str(tmp_path / "o"),
               "--no-progress"])
    assert rc == 2
    assert "crosses itself" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # nothing was started or written
