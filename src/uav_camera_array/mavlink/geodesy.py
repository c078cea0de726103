"""Exact WGS-84 conversions: geodetic <-> ECEF <-> local ENU at a geodetic origin.

GPS_INPUT and SET_GPS_GLOBAL_ORIGIN speak latitude, longitude and height; the
tracker speaks metres in the ENU ``map`` frame whose origin is surveyed in
WGS-84. The chain ENU -> ECEF -> geodetic is exact (no flat-earth
approximation), so the position the autopilot sees at 1 km from the origin is
the same point to well under a millimetre.

Formulas (EPSG Guidance Note 7-2, IOGP Publication 373-7-2):
- geodetic -> ECEF, method 9602: X = (nu + h) cos(lat) cos(lon),
  Y = (nu + h) cos(lat) sin(lon), Z = ((1 - e^2) nu + h) sin(lat),
  nu = a / sqrt(1 - e^2 sin^2 lat);
- ECEF -> geodetic: Bowring's (1976) parametric-latitude formula, iterated to
  convergence (two iterations already reach 1e-12 rad at terrestrial heights);
  height h = p cos(lat) + Z sin(lat) - a sqrt(1 - e^2 sin^2 lat), which stays
  well conditioned at the poles;
- ECEF <-> topocentric ENU, method 9836: the rotation whose rows are east,
  north and up at the origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import UserError

# WGS-84 defining constants (NIMA TR8350.2).
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_B = WGS84_A * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)  # second eccentricity squared


class GeodesyError(UserError, ValueError):
    """A geodetic origin or coordinate is out of range or not finite."""


def geodetic_to_ecef(lat_deg, lon_deg, height) -> np.ndarray:
    """WGS-84 latitude, longitude (degrees) and ellipsoidal height (m) -> ECEF (..., 3) m.

    Inputs broadcast against each other (EPSG method 9602). Raises nothing; NaN in,
    NaN out.
    """
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    h = np.asarray(height, dtype=np.float64)
    sin_lat, cos_lat = np.sin(lat), np.cos(lat)
    nu = WGS84_A / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)
    x = (nu + h) * cos_lat * np.cos(lon)
    y = (nu + h) * cos_lat * np.sin(lon)
    z = ((1.0 - WGS84_E2) * nu + h) * sin_lat
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def ecef_to_geodetic(ecef) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ECEF (..., 3) m -> (latitude deg, longitude deg, ellipsoidal height m).

    Bowring's iteration on the parametric latitude; converged to < 1e-14 rad
    (sub-nanometre) everywhere outside the Earth's centre.
    Raises :class:`GeodesyError` when the last axis is not 3.
    """
    xyz = np.asarray(ecef, dtype=np.float64)
    if xyz.shape[-1:] != (3,):
        raise GeodesyError(
            f"ecef_to_geodetic: expected (..., 3) coordinates, got shape {xyz.shape}"
        )
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    beta = np.arctan2(z, (1.0 - WGS84_F) * p)
    lat = beta
    for _ in range(8):
        lat_new = np.arctan2(
            z + WGS84_EP2 * WGS84_B * np.sin(beta) ** 3,
            p - WGS84_E2 * WGS84_A * np.cos(beta) ** 3,
        )
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(lat_new), np.cos(lat_new))
        done = np.all(np.abs(lat_new - lat) < 1e-15)
        lat = lat_new
        if done:
            break
    sin_lat = np.sin(lat)
    h = p * np.cos(lat) + z * sin_lat - WGS84_A * np.sqrt(1.0 - WGS84_E2 * sin_lat**2)
    return np.degrees(lat), np.degrees(lon), h


def enu_rotation(lat_deg: float, lon_deg: float) -> np.ndarray:
    """(3, 3) rotation ECEF -> ENU at a geodetic point: rows are east, north, up in ECEF
    (EPSG method 9836)."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    return np.array(
        [
            [-so, co, 0.0],
            [-sl * co, -sl * so, cl],
            [cl * co, cl * so, sl],
        ]
    )


@dataclass(frozen=True)
class GeodeticOrigin:
    """The WGS-84 point where the ENU ``map`` frame has its origin (axes: east, north, up).

    ``height`` is the ellipsoidal height (m). Raises :class:`GeodesyError` if the
    latitude is outside [-90, 90], the longitude outside [-180, 180] or any value
    is not finite.
    """

    lat_deg: float
    lon_deg: float
    height: float

    def __post_init__(self) -> None:
        values = (self.lat_deg, self.lon_deg, self.height)
        if not all(np.isfinite(v) for v in values):
            raise GeodesyError(
                f"origin: latitude, longitude and height must be finite, got {values}"
            )
        if not -90.0 <= self.lat_deg <= 90.0:
            raise GeodesyError(f"origin.latitude: {self.lat_deg} is outside [-90, 90] degrees")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise GeodesyError(f"origin.longitude: {self.lon_deg} is outside [-180, 180] degrees")
        object.__setattr__(self, "_ecef", geodetic_to_ecef(self.lat_deg, self.lon_deg, self.height))
        object.__setattr__(self, "_rot", enu_rotation(self.lat_deg, self.lon_deg))

    @property
    def ecef(self) -> np.ndarray:
        """(3,) ECEF position of the origin, m."""
        return self._ecef  # type: ignore[attr-defined]

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) ECEF -> ENU rotation at the origin."""
        return self._rot  # type: ignore[attr-defined]

    def enu_to_ecef(self, enu) -> np.ndarray:
        """Local ENU (..., 3) m -> ECEF (..., 3) m."""
        return np.asarray(enu, dtype=np.float64) @ self.rotation + self.ecef

    def ecef_to_enu(self, ecef) -> np.ndarray:
        """ECEF (..., 3) m -> local ENU (..., 3) m."""
        return (np.asarray(ecef, dtype=np.float64) - self.ecef) @ self.rotation.T

    def enu_to_geodetic(self, enu) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Local ENU (..., 3) m -> (latitude deg, longitude deg, ellipsoidal height m)."""
        return ecef_to_geodetic(self.enu_to_ecef(enu))

    def geodetic_to_enu(self, lat_deg, lon_deg, height) -> np.ndarray:
        """WGS-84 geodetic -> local ENU (..., 3) m."""
        return self.ecef_to_enu(geodetic_to_ecef(lat_deg, lon_deg, height))

    def velocity_enu_to_ned_at(self, velocity_enu, lat_deg: float, lon_deg: float) -> np.ndarray:
        """A velocity in the origin's ENU axes -> NED at the vehicle's own geodetic point.

        The local level at the vehicle differs from the origin's by the angle the
        Earth's normal turns over the distance between them (about 0.009 deg per km);
        GPS_INPUT's vn/ve/vd are in the vehicle's local level, so rotate exactly.
        """
        v_ecef = np.asarray(velocity_enu, dtype=np.float64) @ self.rotation
        e, n, u = v_ecef @ enu_rotation(lat_deg, lon_deg).T
        return np.array([n, e, -u])
