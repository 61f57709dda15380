"""AreaFrame conversions, checked against an exact geodetic -> ECEF -> ENU written here."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import geodesy
from protocol.errors import GeodesyError, OutOfAreaError
from protocol.geodesy import AreaFrame, deg_to_e7, e7_to_deg

A = 6378137.0
F = 1 / 298.257223563
E2 = F * (2 - F)


def exact_ecef(lat_deg, lon_deg, h):
    """Textbook WGS-84 geodetic -> ECEF, independent of the module."""
    la, lo = np.radians(lat_deg), np.radians(lon_deg)
    n = A / np.sqrt(1 - E2 * np.sin(la) ** 2)
    return np.stack(
        [
            (n + h) * np.cos(la) * np.cos(lo),
            (n + h) * np.cos(la) * np.sin(lo),
            (n * (1 - E2) + h) * np.sin(la),
        ],
        axis=-1,
    )


def exact_enu(lat_deg, lon_deg, h, lat0, lon0, h0):
    """ENU of a point in the tangent plane at (lat0, lon0, h0)."""
    d = exact_ecef(lat_deg, lon_deg, h) - exact_ecef(lat0, lon0, h0)
    la, lo = math.radians(lat0), math.radians(lon0)
    e = -math.sin(lo) * d[..., 0] + math.cos(lo) * d[..., 1]
    n = (
        -math.sin(la) * math.cos(lo) * d[..., 0]
        - math.sin(la) * math.sin(lo) * d[..., 1]
        + math.cos(la) * d[..., 2]
    )
    u = (
        math.cos(la) * math.cos(lo) * d[..., 0]
        + math.cos(la) * math.sin(lo) * d[..., 1]
        + math.sin(la) * d[..., 2]
    )
    return e, n, u


FRAME = AreaFrame(lat0_deg=45.0, lon0_deg=7.5, alt0_m=300.0, cell_m=1000.0, shape=(80, 80))


# --- accuracy at 80 km (the figures stated in the module docstring) --------------------------


@pytest.mark.parametrize("lat0", [0.0, 45.0, -60.0, 85.0])
def test_tangent_plane_exact_at_80km(lat0):
    f = AreaFrame(lat0, 179.95, 100.0, 1000.0, (80, 80))  # straddles the antimeridian too
    b = np.radians(np.arange(0.0, 360.0, 2.0))
    n, e = 80e3 * np.cos(b), 80e3 * np.sin(b)
    lat, lon, alt = f.ned_to_latlon(n, e, 0.0)
    ee, nn, uu = exact_enu(lat, lon, alt, lat0, 179.95, 100.0)
    horiz_err = np.hypot(ee - e, nn - n)
    assert horiz_err.max() < 1e-6  # measured ~4e-9 m
    # the point is on the alt0 surface, which lies d^2/2R = ~502 m below the plane
    assert np.all((uu > -506) & (uu < -496))
    # the inverse's altitude residual: the point really is at alt0
    h = geodesy.ecef_to_geodetic(exact_ecef(lat, lon, alt))[2]
    assert np.abs(h - 100.0).max() < 1e-6
    n2, e2, d2 = f.latlon_to_ned(lat, lon, alt)
    assert np.hypot(n2 - n, e2 - e).max() < 1e-6 and np.all(d2 == 0.0)


@pytest.mark.parametrize("lat0", [0.0, 45.0, 60.0])
def test_ground_distance_error_over_80km_area(lat0):
    f = AreaFrame(lat0, 10.0, 100.0, 1000.0, (80, 80))
    g = np.linspace(0, 80e3, 9)
    nn, ee = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    lat, lon, alt = f.ned_to_latlon(nn, ee)
    x = exact_ecef(lat, lon, alt)
    i, j = np.triu_indices(len(nn), 1)
    d_grid = np.hypot(nn[i] - nn[j], ee[i] - ee[j])
    d_true = np.linalg.norm(x[i] - x[j], axis=-1)
    rel = np.abs(d_grid - d_true) / d_grid
    assert rel.max() < 2.0e-4  # stated: at most 0.015 %
    assert np.abs(d_grid - d_true).max() < 6.0  # stated: 5.3 m over the 113 km diagonal


def test_module_ecef_matches_textbook_and_known_points():
    np.testing.assert_allclose(geodesy.geodetic_to_ecef(0, 0, 0), [A, 0, 0], atol=1e-9)
    b = A * (1 - F)
    np.testing.assert_allclose(geodesy.geodetic_to_ecef(90, 0, 0), [0, 0, b], atol=1e-6)
    rng = np.random.default_rng(0)
    la, lo, h = rng.uniform(-89, 89, 500), rng.uniform(-180, 180, 500), rng.uniform(-100, 2e4, 500)
    x = exact_ecef(la, lo, h)
    np.testing.assert_allclose(geodesy.geodetic_to_ecef(la, lo, h), x, atol=1e-6)
    la2, lo2, h2 = geodesy.ecef_to_geodetic(x)
    np.testing.assert_allclose(la2, la, atol=1e-11)
    np.testing.assert_allclose(lo2, lo, atol=1e-11)
    np.testing.assert_allclose(h2, h, atol=1e-6)
    e, n, u = exact_enu(la[:5], lo[:5], h[:5], 45.0, 7.5, 300.0)
    np.testing.assert_allclose(
        geodesy.ecef_to_enu(x[:5], 45.0, 7.5, 300.0), np.stack([e, n, u], -1), atol=1e-6
    )


# --- cells and NED ---------------------------------------------------------------------------


def test_cell_centres_and_floor():
    n, e = FRAME.cell_to_ned(0, 0)
    assert (n, e) == (500.0, 500.0)
    n, e = FRAME.cell_to_ned(np.array([3, 79]), np.array([2, 0]))
    assert n.tolist() == [2500.0, 500.0] and e.tolist() == [3500.0, 79500.0]
    ix, iy = FRAME.ned_to_cell([0.0, 999.999, 1000.0, 79999.9], [0.0, 1500.0, 0.0, 42.0])
    assert ix.tolist() == [0, 1, 0, 0] and iy.tolist() == [0, 0, 1, 79]
    assert FRAME.ned_to_cell(500.0, 2500.0) == (2, 0)


def test_ned_to_cell_out_of_area():
    for n, e in [(-0.001, 10.0), (10.0, -1.0), (80000.001, 10.0), (10.0, 80000.001)]:
        with pytest.raises(OutOfAreaError):
            FRAME.ned_to_cell(n, e)
    with pytest.raises(OutOfAreaError, match="outside"):
        FRAME.ned_to_cell([10.0, 90000.0], [10.0, 10.0])
    with pytest.raises(OutOfAreaError):
        FRAME.ned_to_cell(float("nan"), 10.0)
    with pytest.raises(OutOfAreaError):
        FRAME.cell_to_ned(80, 0)
    with pytest.raises(GeodesyError):
        FRAME.cell_to_ned(1.5, 0)


def test_contains():
    assert FRAME.contains_ned(0.0, 0.0) and not FRAME.contains_ned(80000.01, 0.0)
    assert FRAME.contains_ned(-1e-7, 80000.0) and FRAME.ned_to_cell(-1e-7, 80000.0) == (79, 0)
    m = FRAME.contains_ned(np.array([1.0, -1.0, np.nan]), np.array([1.0, 1.0, 1.0]))
    assert m.tolist() == [True, False, False]
    lat, lon = FRAME.cell_to_latlon(np.array([0, 79]), np.array([0, 79]))
    assert FRAME.contains_latlon(lat, lon).tolist() == [True, True]
    assert not FRAME.contains_latlon(44.99, 7.5)
    assert not FRAME.contains_latlon(-45.0, 7.5 + 180)  # far side of the globe
    assert FRAME.contains_cell(79, 79) and not FRAME.contains_cell(-1, 0)


def test_every_cell_centre_maps_back_to_its_cell():
    ix, iy = np.meshgrid(np.arange(80), np.arange(80), indexing="ij")
    lat, lon = FRAME.cell_to_latlon(ix, iy)
    jx, jy = FRAME.latlon_to_cell(lat, lon)
    assert np.array_equal(jx, ix) and np.array_equal(jy, iy)
    assert lat.shape == (80, 80)


def test_latlon_to_cell_out_of_area():
    with pytest.raises(OutOfAreaError):
        FRAME.latlon_to_cell(44.9, 7.6)
    with pytest.raises(OutOfAreaError):
        FRAME.latlon_to_cell(-45.0, -172.5)


def test_origin_and_directions():
    lat, lon, alt = FRAME.ned_to_latlon(0.0, 0.0, 0.0)
    assert (lat, lon, alt) == pytest.approx((45.0, 7.5, 300.0), abs=1e-12)
    lat, lon, alt = FRAME.ned_to_latlon(1000.0, 0.0, 50.0)
    assert lat > 45.0 and lon == pytest.approx(7.5, abs=1e-9) and alt == 250.0
    lat, lon, _ = FRAME.ned_to_latlon(0.0, 1000.0)
    assert lon > 7.5
    # 1 km north is ~0.009 deg of latitude at 45 deg
    assert FRAME.ned_to_latlon(1000.0, 0.0)[0] - 45.0 == pytest.approx(1000 / 111132, rel=1e-3)
    n, e, d = FRAME.latlon_to_ned(45.0, 7.5)
    assert (n, e, d) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)


def test_scalar_in_scalar_out_and_broadcasting():
    lat, lon, alt = FRAME.ned_to_latlon(10.0, 20.0)
    assert np.ndim(lat) == 0 and isinstance(float(lat), float)
    lat, lon, alt = FRAME.ned_to_latlon(np.zeros((3, 4)), 5.0, np.arange(4.0))
    assert lat.shape == lon.shape == alt.shape == (3, 4)
    n, e, d = FRAME.latlon_to_ned(np.full(5, 45.01), 7.51, 310.0)
    assert n.shape == e.shape == d.shape == (5,) and np.all(d == -10.0)


def test_antimeridian_area():
    f = AreaFrame(-17.0, 179.9, 0.0, 500.0, (60, 20))
    lat, lon = f.cell_to_latlon(np.arange(60), np.zeros(60, int))
    assert lon.min() < -179.0 and lon.max() > 179.0
    ix, _ = f.latlon_to_cell(lat, lon)
    assert ix.tolist() == list(range(60))


def test_nan_rejected():
    with pytest.raises(GeodesyError):
        FRAME.ned_to_latlon(float("nan"), 0.0)
    with pytest.raises(GeodesyError):
        FRAME.latlon_to_ned(45.0, float("inf"))
    with pytest.raises(GeodesyError):
        FRAME.latlon_to_ned(45.0, 7.5, float("nan"))


@pytest.mark.parametrize(
    "kw",
    [
        dict(lat0_deg=89.0),
        dict(lon0_deg=181.0),
        dict(alt0_m=float("nan")),
        dict(cell_m=0.0),
        dict(cell_m=-5.0),
        dict(shape=(0, 5)),
        dict(shape=(5,)),
        dict(shape=(2.5, 3)),
        dict(shape=(5000, 5)),
        dict(alt0_m=2e5),
    ],
)
def test_invalid_frames(kw):
    base = dict(lat0_deg=10.0, lon0_deg=20.0, alt0_m=0.0, cell_m=250.0, shape=(10, 10))
    base.update(kw)
    with pytest.raises(GeodesyError):
        AreaFrame(**base)


def test_frame_is_frozen_and_comparable():
    f2 = AreaFrame(45.0, 7.5, 300.0, 1000.0, (80, 80))
    assert f2 == FRAME and f2.size_m == (80000.0, 80000.0)
    with pytest.raises(AttributeError):
        FRAME.cell_m = 5.0  # type: ignore[misc]


def test_e7_helpers():
    assert deg_to_e7(45.1234567) == 451234567
    assert deg_to_e7(np.array([-35.363261, 149.16523])).tolist() == [-353632610, 1491652300]
    assert e7_to_deg(451234567) == pytest.approx(45.1234567, abs=1e-12)
    with pytest.raises(GeodesyError):
        deg_to_e7(float("nan"))


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-80, 80),
    st.floats(-180, 180),
    st.floats(0.0, 79_999.0),
    st.floats(0.0, 79_999.0),
    st.floats(-500, 500),
)
def test_property_round_trip(lat0, lon0, n, e, d):
    f = AreaFrame(lat0, lon0, 50.0, 1000.0, (80, 80))
    lat, lon, alt = f.ned_to_latlon(n, e, d)
    n2, e2, d2 = f.latlon_to_ned(lat, lon, alt)
    assert abs(n2 - n) < 1e-6 and abs(e2 - e) < 1e-6 and abs(d2 - d) < 1e-9
    assert f.latlon_to_cell(lat, lon) == f.ned_to_cell(n, e) or (
        # a point within rounding of a cell edge may land on either side
        min(n % 1000, e % 1000, 1000 - n % 1000, 1000 - e % 1000) < 1e-5
    )


def test_local_linear_matches_the_exact_frame_near_its_point() -> None:
    """LocalLinear (the agent's per-sample distance) is within 0.5 m of the exact
    conversion within 1.5 km of its point, and rejects non-finite input."""
    import math

    from protocol.errors import GeodesyError
    from protocol.geodesy import AreaFrame, LocalLinear

    frame = AreaFrame(-35.3632621, 149.1652374, 584.0, 1000.0, (80, 80))
    cn, ce = (float(v) for v in frame.cell_to_ned(np.int64(70), np.int64(75)))
    clat, clon, _ = frame.ned_to_latlon(cn, ce)
    lin = LocalLinear.at(frame, float(clat), float(clon))
    rng = np.random.default_rng(0)
    worst = 0.0
    for dn, de in rng.uniform(-1500.0, 1500.0, (500, 2)):
        lat, lon, _ = frame.ned_to_latlon(cn + dn, ce + de)
        n, e = lin.offset_m(float(lat), float(lon))
        worst = max(worst, math.hypot(n - dn, e - de))
    assert worst < 0.5  # ~d^2 / R: 0.35 m at 1.5 km
    assert lin.distance_m(float(clat), float(clon)) < 1e-6
    with pytest.raises(GeodesyError):
        lin.distance_m(math.nan, 149.0)
