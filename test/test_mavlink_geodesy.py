"""WGS-84 geodesy against independently published reference values, to millimetres.

References (IOGP Publication 373-7-2, "Geomatics Guidance Note 7, part 2:
Coordinate Conversions and Transformations including Formulas", worked examples):
- method 9602 (geographic/geocentric): the North Sea point 53 deg 48' 33.820" N,
  2 deg 07' 46.380" E, ellipsoidal height 73.0 m on WGS 84 has geocentric
  X = 3 771 793.968 m, Y = 140 253.342 m, Z = 5 124 304.349 m;
- method 9836 / 9837 (geocentric / geographic <-> topocentric): with the topocentric
  origin at 55 deg N, 5 deg E, 200 m (X0 = 3 652 755.3058 m, Y0 = 319 574.6799 m,
  Z0 = 5 201 547.3536 m) that point is at U (east) = -189 013.869 m,
  V (north) = -128 642.040 m, W (up) = -4 220.171 m.
The published values have 3 decimals (mm), so agreement is required to half a
millimetre plus the float64 round-off of metre-scale numbers near 6.4e6 m.
"""

from __future__ import annotations

import numpy as np
import pytest

from uav_camera_array.mavlink.geodesy import (
    WGS84_A,
    WGS84_B,
    GeodesyError,
    GeodeticOrigin,
    ecef_to_geodetic,
    geodetic_to_ecef,
)

NORTH_SEA_LAT = 53.0 + 48.0 / 60.0 + 33.820 / 3600.0
NORTH_SEA_LON = 2.0 + 7.0 / 60.0 + 46.380 / 3600.0
NORTH_SEA_H = 73.0
NORTH_SEA_ECEF = (3771793.968, 140253.342, 5124304.349)
ORIGIN_ECEF = (3652755.3058, 319574.6799, 5201547.3536)
NORTH_SEA_ENU = (-189013.869, -128642.040, -4220.171)
MM = 0.5e-3 + 1e-6  # half the last published digit
DEG_PER_M = 1.0 / 111_000.0  # a degree of latitude is ~111 km


def test_geodetic_to_ecef_matches_the_epsg_9602_example():
    xyz = geodetic_to_ecef(NORTH_SEA_LAT, NORTH_SEA_LON, NORTH_SEA_H)
    np.testing.assert_allclose(xyz, NORTH_SEA_ECEF, rtol=0, atol=MM)


def test_ecef_to_geodetic_matches_the_epsg_9602_example():
    lat, lon, h = ecef_to_geodetic(NORTH_SEA_ECEF)
    # The published ECEF is itself rounded to 0.5 mm per axis: allow 1 mm back.
    assert abs(lat - NORTH_SEA_LAT) < 1e-3 * DEG_PER_M
    assert abs(lon - NORTH_SEA_LON) < 1e-3 * DEG_PER_M / np.cos(np.radians(NORTH_SEA_LAT))
    assert abs(h - NORTH_SEA_H) < 1e-3


def test_topocentric_origin_matches_the_epsg_9836_example():
    origin = GeodeticOrigin(55.0, 5.0, 200.0)
    np.testing.assert_allclose(origin.ecef, ORIGIN_ECEF, rtol=0, atol=0.5e-4 + 1e-6)


def test_ecef_to_enu_matches_the_epsg_9836_example():
    origin = GeodeticOrigin(55.0, 5.0, 200.0)
    np.testing.assert_allclose(origin.ecef_to_enu(NORTH_SEA_ECEF), NORTH_SEA_ENU, rtol=0, atol=MM)


def test_geodetic_to_enu_matches_the_epsg_9837_example():
    origin = GeodeticOrigin(55.0, 5.0, 200.0)
    enu = origin.geodetic_to_enu(NORTH_SEA_LAT, NORTH_SEA_LON, NORTH_SEA_H)
    np.testing.assert_allclose(enu, NORTH_SEA_ENU, rtol=0, atol=MM)


def test_enu_to_geodetic_inverts_the_epsg_9837_example():
    origin = GeodeticOrigin(55.0, 5.0, 200.0)
    lat, lon, h = origin.enu_to_geodetic(np.array(NORTH_SEA_ENU))
    assert abs(lat - NORTH_SEA_LAT) < 1e-3 * DEG_PER_M
    assert abs(h - NORTH_SEA_H) < 1e-3


@pytest.mark.parametrize(
    "lat, lon, h, xyz",
    [
        (0.0, 0.0, 0.0, (WGS84_A, 0.0, 0.0)),
        (0.0, 90.0, 100.0, (0.0, WGS84_A + 100.0, 0.0)),
        (90.0, 0.0, 0.0, (0.0, 0.0, WGS84_B)),
        (-90.0, 45.0, 10.0, (0.0, 0.0, -(WGS84_B + 10.0))),
    ],
    ids=["equator-greenwich", "equator-90E", "north-pole", "south-pole"],
)
def test_axis_points_follow_from_the_ellipsoid_definition(lat, lon, h, xyz):
    np.testing.assert_allclose(geodetic_to_ecef(lat, lon, h), xyz, rtol=0, atol=1e-6)
    lat2, _, h2 = ecef_to_geodetic(np.asarray(xyz, dtype=float))
    assert lat2 == pytest.approx(lat, abs=1e-12) and h2 == pytest.approx(h, abs=1e-6)


def test_round_trip_is_sub_millimetre_everywhere_from_sea_level_to_orbit():
    rng = np.random.default_rng(7)
    lat = np.degrees(np.arcsin(rng.uniform(-1, 1, 5000)))
    lon = rng.uniform(-180, 180, 5000)
    h = rng.uniform(-500, 400_000, 5000)
    xyz = geodetic_to_ecef(lat, lon, h)
    back = geodetic_to_ecef(*ecef_to_geodetic(xyz))
    assert np.max(np.linalg.norm(back - xyz, axis=-1)) < 1e-6


def test_enu_round_trip_over_a_landing_area():
    origin = GeodeticOrigin(-33.9, 151.2, 40.0)
    enu = np.random.default_rng(1).uniform(-5000, 5000, (1000, 3)) * (1, 1, 0.1)
    back = origin.geodetic_to_enu(*origin.enu_to_geodetic(enu))
    assert np.max(np.abs(back - enu)) < 1e-6


def test_velocity_is_rotated_into_the_vehicles_own_local_level():
    origin = GeodeticOrigin(0.0, 0.0, 0.0)
    # The origin's east axis is ECEF +Y, which is "up" for a vehicle at 0 N 90 E.
    v = origin.velocity_enu_to_ned_at([1.0, 0.0, 0.0], 0.0, 90.0)
    np.testing.assert_allclose(v, [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(
        origin.velocity_enu_to_ned_at([0.0, 2.0, 0.0], 0.0, 0.0), [2.0, 0.0, 0.0]
    )


@pytest.mark.parametrize(
    "lat, lon, h", [(91.0, 0.0, 0.0), (0.0, 181.0, 0.0), (0.0, 0.0, float("nan"))]
)
def test_unusable_origins_are_refused(lat, lon, h):
    with pytest.raises(GeodesyError, match="origin"):
        GeodeticOrigin(lat, lon, h)
