"""Search-area geodesy: grid cell <-> local NED metres <-> WGS-84 lat/lon/alt.

A search area is anchored at a WGS-84 origin ``(lat0_deg, lon0_deg, alt0_m)`` at its
**south-west corner** (the outer corner of cell ``(0, 0)``). Cells are ``cell_m``
square; the grid has ``shape = (nx, ny)`` with ``ix`` growing east and ``iy``
north (see ``autonomy/grid.py``). Cell ``(ix, iy)`` covers
``east in [ix*cell_m, (ix+1)*cell_m)`` and ``north in [iy*cell_m, (iy+1)*cell_m)``;
its centre is ``north = (iy+0.5)*cell_m, east = (ix+0.5)*cell_m``.

Local frame ("NED"), the tangent-plane model:

* ``north_m, east_m`` are the **exact** coordinates in the tangent plane of the WGS-84
  ellipsoid at the origin, of the point at the origin's altitude ``alt0_m`` (an
  orthographic projection; computed through ECEF, see :func:`geodetic_to_ecef`).
  The grid is a square grid in that plane, so a cell's position does not depend on
  the altitude a vehicle flies at.
* ``down_m = alt0_m - alt_m``: height is altitude above the ellipsoid, not distance
  from the plane, so a vehicle holding altitude has a constant ``down_m``.

Error of the model at 80 km from the origin (measured in ``tests/protocol/test_geodesy.py``
against an exact geodetic -> ECEF -> ENU computation written there):

* **horizontal position** against the exact ENU tangent plane: < 1e-8 m (rounding);
  ``latlon_to_ned(ned_to_latlon(x))`` round-trips to < 1e-8 m.
* **ground distances**: the grid distance between two points of an 80 km x 80 km area
  differs from their exact straight-line (ECEF chord) distance on the ``alt0_m``
  surface by at most 0.015 % (5.3 m over the 113 km diagonal), at any latitude. This
  is the plane's foreshortening of a curved surface, ``~theta^2/2`` with
  ``theta = d/R``; at 10 km it is 64x smaller.
* **vertical**: the plane rises ``d^2 / (2 R)`` = 502 m above the ellipsoid at 80 km.
  ``down_m`` deliberately does not follow the plane (see above), so this is not an
  error of the conversion but the reason not to read ``down_m`` as plane distance.

``ned_to_latlon`` inverts the projection with three Newton steps along the plane normal
(altitude residual < 1e-6 m); ``ecef_to_geodetic`` is Bowring's formula refined, accurate
to < 1e-8 m. The origin must be within +-85 deg latitude and the area at most 1000 km
on a side; it may straddle the antimeridian. Longitudes are returned in [-180, 180].

Every conversion broadcasts over numpy arrays; a scalar input gives a numpy scalar.
Points within :data:`EDGE_TOL_M` (1 um) outside an edge count as inside, so a
corner survives a lat/lon round trip. Bad input (NaN, a point outside the area
where a cell is asked for) raises
:class:`~protocol.errors.GeodesyError` / :class:`~protocol.errors.OutOfAreaError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from protocol.errors import GeodesyError, OutOfAreaError

#: WGS-84 semi-major axis, metres
WGS84_A_M = 6378137.0
#: WGS-84 flattening
WGS84_F = 1.0 / 298.257223563
#: WGS-84 first eccentricity squared
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

#: largest |latitude| of an origin, degrees (the model degenerates at the poles)
MAX_ORIGIN_LAT_DEG = 85.0
#: a point this close outside the area's edge counts as inside (absorbs the rounding of
#: a lat/lon round trip, ~1e-9 m), metres
EDGE_TOL_M = 1e-6
#: largest side of a search area, metres
MAX_AREA_M = 1_000_000.0

E7 = 1e7


def deg_to_e7(deg: ArrayLike) -> Any:
    """Degrees -> integer 1e-7 degrees (MAVLink ``lat``/``lon`` fields), rounded."""
    a = np.asarray(deg, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise GeodesyError("latitude/longitude is not finite")
    return np.rint(a * E7).astype(np.int64)[()]


def e7_to_deg(e7: ArrayLike) -> Any:
    """Integer 1e-7 degrees -> degrees (float64)."""
    return (np.asarray(e7, dtype=np.float64) / E7)[()]


def _finite(name: str, *arrays: NDArray[np.float64]) -> None:
    for a in arrays:
        if not np.all(np.isfinite(a)):
            raise GeodesyError(f"{name} is not finite (NaN or inf)")


@dataclass(frozen=True)
class AreaFrame:
    """A rectangular search area anchored at its south-west corner.

    ``shape = (nx, ny)``: ``nx`` cells east, ``ny`` cells north.
    """

    lat0_deg: float
    lon0_deg: float
    alt0_m: float
    cell_m: float
    shape: tuple[int, int]
    _origin_ecef: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _rot_enu: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _r_m: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        vals = (self.lat0_deg, self.lon0_deg, self.alt0_m, self.cell_m)
        if not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in vals
        ):
            raise GeodesyError(f"area origin/cell size must be finite numbers, got {vals}")
        if abs(self.lat0_deg) > MAX_ORIGIN_LAT_DEG:
            raise GeodesyError(
                f"origin latitude {self.lat0_deg} deg is beyond +-{MAX_ORIGIN_LAT_DEG} deg"
            )
        if not -180.0 <= self.lon0_deg <= 180.0:
            raise GeodesyError(f"origin longitude {self.lon0_deg} deg is not in [-180, 180]")
        if not -1000.0 <= self.alt0_m <= 100_000.0:
            raise GeodesyError(f"origin altitude {self.alt0_m} m is not in [-1000, 100000]")
        if self.cell_m <= 0:
            raise GeodesyError(f"cell size {self.cell_m} m must be > 0")
        try:
            nx, ny = (int(v) for v in self.shape)
        except (TypeError, ValueError):
            raise GeodesyError(f"shape must be (nx, ny), got {self.shape!r}") from None
        if nx < 1 or ny < 1 or (nx, ny) != tuple(self.shape):
            raise GeodesyError(f"shape must be two positive integers, got {self.shape!r}")
        if max(nx, ny) * self.cell_m > MAX_AREA_M:
            raise GeodesyError(f"area larger than {MAX_AREA_M / 1000:.0f} km on a side")
        object.__setattr__(self, "shape", (nx, ny))
        object.__setattr__(
            self, "_origin_ecef", geodetic_to_ecef(self.lat0_deg, self.lon0_deg, self.alt0_m)
        )
        object.__setattr__(self, "_rot_enu", _enu_rotation(self.lat0_deg, self.lon0_deg))
        s = math.sin(math.radians(self.lat0_deg))
        w = 1.0 - WGS84_E2 * s * s
        # Gaussian mean radius at the origin, for the first guess of the inverse
        r = WGS84_A_M * math.sqrt(1.0 - WGS84_E2) / w
        object.__setattr__(self, "_r_m", r + self.alt0_m)

    # --- extents ---------------------------------------------------------------------------

    @property
    def size_m(self) -> tuple[float, float]:
        """Area extent ``(east_m, north_m)``."""
        return (self.shape[0] * self.cell_m, self.shape[1] * self.cell_m)

    def contains_ned(self, north_m: ArrayLike, east_m: ArrayLike) -> Any:
        """True where ``(north_m, east_m)`` lies inside the area (False for NaN)."""
        n = np.asarray(north_m, dtype=np.float64)
        e = np.asarray(east_m, dtype=np.float64)
        w, h = self.size_m
        t = EDGE_TOL_M
        return ((e >= -t) & (e < w + t) & (n >= -t) & (n < h + t))[()]

    def contains_latlon(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> Any:
        """True where ``(lat_deg, lon_deg)`` lies inside the area (False for NaN)."""
        n, e = self._latlon_to_ne(lat_deg, lon_deg)
        return self.contains_ned(n, e)

    def contains_cell(self, ix: ArrayLike, iy: ArrayLike) -> Any:
        """True where cell ``(ix, iy)`` is in the grid."""
        x = np.asarray(ix)
        y = np.asarray(iy)
        return ((x >= 0) & (x < self.shape[0]) & (y >= 0) & (y < self.shape[1]))[()]

    # --- cell <-> NED ----------------------------------------------------------------------

    def cell_to_ned(self, ix: ArrayLike, iy: ArrayLike) -> tuple[Any, Any]:
        """Cell -> its centre ``(north_m, east_m)``. Raises :class:`OutOfAreaError`."""
        x = np.asarray(ix)
        y = np.asarray(iy)
        if x.dtype.kind not in "iu" or y.dtype.kind not in "iu":
            raise GeodesyError(f"cell indices must be integers, got {x.dtype}/{y.dtype}")
        if not np.all(self.contains_cell(x, y)):
            raise OutOfAreaError(f"cell outside the {self.shape} grid")
        return ((y + 0.5) * self.cell_m)[()], ((x + 0.5) * self.cell_m)[()]

    def ned_to_cell(self, north_m: ArrayLike, east_m: ArrayLike) -> tuple[Any, Any]:
        """``(north_m, east_m)`` -> the cell ``(ix, iy)`` containing it (int64).

        Raises :class:`OutOfAreaError` if any point is outside the area (or NaN).
        """
        n = np.asarray(north_m, dtype=np.float64)
        e = np.asarray(east_m, dtype=np.float64)
        inside = self.contains_ned(n, e)
        if not np.all(inside):
            bad = np.argwhere(~np.atleast_1d(inside))[0]
            nb = np.atleast_1d(np.broadcast_to(n, np.shape(inside)))[tuple(bad)]
            eb = np.atleast_1d(np.broadcast_to(e, np.shape(inside)))[tuple(bad)]
            raise OutOfAreaError(
                f"point north={nb:.1f} m east={eb:.1f} m is outside the "
                f"{self.size_m[0]:.0f} x {self.size_m[1]:.0f} m area"
            )
        ix = np.floor(e / self.cell_m).astype(np.int64)
        iy = np.floor(n / self.cell_m).astype(np.int64)
        # points within EDGE_TOL_M outside an edge belong to the edge cell
        ix = np.clip(ix, 0, self.shape[0] - 1)
        iy = np.clip(iy, 0, self.shape[1] - 1)
        return ix[()], iy[()]

    # --- NED <-> lat/lon/alt ---------------------------------------------------------------

    def ned_to_latlon(
        self, north_m: ArrayLike, east_m: ArrayLike, down_m: ArrayLike = 0.0
    ) -> tuple[Any, Any, Any]:
        """Local ``(north_m, east_m, down_m)`` -> ``(lat_deg, lon_deg, alt_m)``."""
        n = np.asarray(north_m, dtype=np.float64)
        e = np.asarray(east_m, dtype=np.float64)
        d = np.asarray(down_m, dtype=np.float64)
        _finite("NED position", n, e, d)
        n, e, d = np.broadcast_arrays(n, e, d)
        # Find the point at altitude alt0 whose tangent-plane projection is (e, n): move
        # along the plane's normal (horizontal stays exact) until the altitude is alt0.
        u = -(n * n + e * e) / (2.0 * self._r_m)
        for _ in range(_INVERSE_ITERATIONS):
            lat, lon, h = ecef_to_geodetic(self._enu_to_ecef(e, n, u))
            u = u - (h - self.alt0_m)
        lat, lon, _ = ecef_to_geodetic(self._enu_to_ecef(e, n, u))
        return lat[()], lon[()], (self.alt0_m - d)[()]

    def _enu_to_ecef(
        self, e: NDArray[np.float64], n: NDArray[np.float64], u: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        return np.stack((e, n, u), axis=-1) @ self._rot_enu + self._origin_ecef

    def _latlon_to_ne(
        self, lat_deg: ArrayLike, lon_deg: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        lat = np.asarray(lat_deg, dtype=np.float64)
        lon = np.asarray(lon_deg, dtype=np.float64)
        enu = (geodetic_to_ecef(lat, lon, self.alt0_m) - self._origin_ecef) @ self._rot_enu.T
        e, n = enu[..., 0], enu[..., 1]
        # a point on the far side of the globe also projects into the plane: mark it NaN
        far = enu[..., 2] < -0.5 * self._r_m
        if np.any(far):
            n = np.where(far, np.nan, n)
            e = np.where(far, np.nan, e)
        return n, e

    def latlon_to_ned(
        self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike | None = None
    ) -> tuple[Any, Any, Any]:
        """``(lat_deg, lon_deg, alt_m)`` -> local ``(north_m, east_m, down_m)``.

        ``alt_m=None`` gives ``down_m = 0`` (a point at the origin's altitude).
        """
        lat = np.asarray(lat_deg, dtype=np.float64)
        lon = np.asarray(lon_deg, dtype=np.float64)
        _finite("lat/lon", lat, lon)
        n, e = self._latlon_to_ne(lat, lon)
        d = np.zeros(()) if alt_m is None else self.alt0_m - np.asarray(alt_m, dtype=np.float64)
        _finite("lat/lon/alt", n, e, d)
        n, e, d = np.broadcast_arrays(n, e, d)
        return n[()], e[()], d[()]

    # --- cell <-> lat/lon ------------------------------------------------------------------

    def cell_to_latlon(self, ix: ArrayLike, iy: ArrayLike) -> tuple[Any, Any]:
        """Cell -> lat/lon (deg) of its centre. Raises :class:`OutOfAreaError`."""
        n, e = self.cell_to_ned(ix, iy)
        lat, lon, _ = self.ned_to_latlon(n, e)
        return lat, lon

    def latlon_to_cell(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> tuple[Any, Any]:
        """Lat/lon (deg) -> the cell containing it. Raises :class:`OutOfAreaError`."""
        n, e = self._latlon_to_ne(lat_deg, lon_deg)
        return self.ned_to_cell(n, e)


# --- exact geodesy ----------------------------------------------------------------------

#: iterations of the NED -> geodetic inverse; each cuts the altitude residual by ~1e-4
_INVERSE_ITERATIONS = 3


@dataclass(frozen=True)
class LocalLinear:
    """The frame's lat/lon -> north/east map linearised at one point (a cell centre, say):
    scalar, allocation-free, for code that converts many samples near one point.

    Built by :meth:`at` from the exact conversion (finite differences of ``1e-4`` deg);
    the neglected second-order term is ~d^2 / R: measured 0.27 m at most within 1.5 km.
    """

    lat0_deg: float
    lon0_deg: float
    n_per_lat: float
    n_per_lon: float
    e_per_lat: float
    e_per_lon: float

    @classmethod
    def at(cls, frame: AreaFrame, lat_deg: float, lon_deg: float) -> LocalLinear:
        h = 1e-4
        n0, e0, _ = frame.latlon_to_ned(lat_deg, lon_deg)
        n1, e1, _ = frame.latlon_to_ned(lat_deg + h, lon_deg)
        n2, e2, _ = frame.latlon_to_ned(lat_deg, lon_deg + h)
        n0, e0, n1, e1, n2, e2 = (float(v) for v in (n0, e0, n1, e1, n2, e2))
        return cls(float(lat_deg), float(lon_deg), (n1 - n0) / h, (n2 - n0) / h,
                   (e1 - e0) / h, (e2 - e0) / h)

    def offset_m(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """North/east metres of ``lat, lon`` from the linearisation point."""
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
            raise GeodesyError(f"lat/lon {lat_deg}, {lon_deg} is not finite")
        dlat = lat_deg - self.lat0_deg
        dlon = (lon_deg - self.lon0_deg + 180.0) % 360.0 - 180.0
        return (self.n_per_lat * dlat + self.n_per_lon * dlon,
                self.e_per_lat * dlat + self.e_per_lon * dlon)

    def distance_m(self, lat_deg: float, lon_deg: float) -> float:
        """Horizontal distance (m) of ``lat, lon`` from the linearisation point."""
        return math.hypot(*self.offset_m(lat_deg, lon_deg))


def _enu_rotation(lat0_deg: float, lon0_deg: float) -> NDArray[np.float64]:
    """Rows are the east, north, up unit vectors of the origin, in ECEF."""
    la = math.radians(lat0_deg)
    lo = math.radians(lon0_deg)
    sl, cl, so, co = math.sin(la), math.cos(la), math.sin(lo), math.cos(lo)
    return np.array(
        [[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]], dtype=np.float64
    )


def geodetic_to_ecef(lat_deg: ArrayLike, lon_deg: ArrayLike, h_m: ArrayLike) -> NDArray[np.float64]:
    """Exact WGS-84 geodetic -> ECEF, metres. Output shape ``(..., 3)``."""
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    h = np.asarray(h_m, dtype=np.float64)
    s = np.sin(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * s * s)
    x = (n + h) * np.cos(lat) * np.cos(lon)
    y = (n + h) * np.cos(lat) * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + h) * s
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def ecef_to_geodetic(
    xyz_m: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """WGS-84 ECEF ``(..., 3)`` -> ``(lat_deg, lon_deg, h_m)``.

    Bowring's closed form followed by one fixed-point refinement: better than 1e-6 m
    from the ground to far above aircraft altitudes (not valid at the Earth's centre).
    """
    p3 = np.asarray(xyz_m, dtype=np.float64)
    x, y, z = p3[..., 0], p3[..., 1], p3[..., 2]
    b = WGS84_A_M * (1.0 - WGS84_F)
    ep2 = (WGS84_A_M**2 - b**2) / b**2
    p = np.hypot(x, y)
    th = np.arctan2(z * WGS84_A_M, p * b)
    st, ct = np.sin(th), np.cos(th)
    lat = np.arctan2(z + ep2 * b * st**3, p - WGS84_E2 * WGS84_A_M * ct**3)
    for _ in range(2):
        s = np.sin(lat)
        nr = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * s * s)
        lat = np.arctan2(z + WGS84_E2 * nr * s, p)
    s, c = np.sin(lat), np.cos(lat)
    h = p * c + z * s - WGS84_A_M * np.sqrt(1.0 - WGS84_E2 * s * s)
    return np.degrees(lat), np.degrees(np.arctan2(y, x)), h


def ecef_to_enu(
    xyz_m: ArrayLike, lat0_deg: float, lon0_deg: float, h0_m: float
) -> NDArray[np.float64]:
    """Exact ECEF -> east/north/up of the tangent plane at a geodetic origin.

    ``xyz_m`` has shape ``(..., 3)``; so has the result ``(east, north, up)``.
    """
    p = np.asarray(xyz_m, dtype=np.float64) - geodetic_to_ecef(lat0_deg, lon0_deg, h0_m)
    return p @ _enu_rotation(lat0_deg, lon0_deg).T
