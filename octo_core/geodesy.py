"""NED about home <-> WGS-84 latitude, longitude, altitude.

The local frame is the exact tangent plane at home (NED axes, origin at home), so the
conversion goes through Earth-centred Earth-fixed coordinates: NED -> ECEF is a rotation
and a shift, ECEF -> geodetic uses Bowring's iteration. Both directions are exact to well
below a millimetre over any distance (a flat "metres per degree" approximation errs by
~0.7 m at 3 km: the plane falls away from the ellipsoid by d²/2R).

Altitudes are AMSL as MAVLink reports them (HIL_GPS `alt`, HIL_STATE_QUATERNION `alt`).
Over a few kilometres the geoid undulation is constant, so AMSL altitude is treated as
height above the ellipsoid shifted by that constant, which cancels in every difference.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

WGS84_A = 6378137.0  # semi-major axis, m
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
WGS84_B = WGS84_A * (1.0 - WGS84_F)  # semi-minor axis, m
_EP2 = WGS84_E2 / (1.0 - WGS84_E2)  # second eccentricity squared


@dataclass(frozen=True)
class Home:
    """Origin of the local NED frame: latitude, longitude (deg) and altitude AMSL (m)."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.lat_deg, self.lon_deg, self.alt_m)):
            raise ValueError(f"home must be finite, got {self}")
        if not -90.0 < self.lat_deg < 90.0:
            raise ValueError(f"home latitude must be inside (-90, 90) deg, got {self.lat_deg}")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise ValueError(f"home longitude must be inside [-180, 180] deg, got {self.lon_deg}")


DEFAULT_HOME = Home()  # PX4 SITL's default home (Zurich)


def parse_home(text: str) -> Home:
    """Parse "LAT,LON,ALT" (degrees, degrees, metres AMSL), as `--home` takes it."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 3:
        raise ValueError(f"home must be LAT,LON,ALT, got {text!r}")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError as exc:
        raise ValueError(f"home must be three numbers LAT,LON,ALT, got {text!r}") from exc
    return Home(lat, lon, alt)


def geodetic_to_ecef(lat_deg: float, lon_deg: float, h_m: float) -> np.ndarray:
    """ECEF position (m) of a geodetic point (WGS-84)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl = math.sin(lat), math.cos(lat)
    n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * sl * sl)
    return np.array([(n + h_m) * cl * math.cos(lon),
                     (n + h_m) * cl * math.sin(lon),
                     (n * (1.0 - WGS84_E2) + h_m) * sl])


def ecef_to_geodetic(ecef: np.ndarray) -> tuple[float, float, float]:
    """Geodetic latitude, longitude (deg) and height (m) of an ECEF point (Bowring, 3 passes)."""
    x, y, z = (float(v) for v in ecef)
    p = math.hypot(x, y)
    lon = math.atan2(y, x)
    # Bowring's parametric-latitude start converges to ~1e-12 rad in two passes near the surface.
    beta = math.atan2(z * WGS84_A, p * WGS84_B)
    lat = 0.0
    for _ in range(3):
        lat = math.atan2(z + _EP2 * WGS84_B * math.sin(beta) ** 3,
                         p - WGS84_E2 * WGS84_A * math.cos(beta) ** 3)
        beta = math.atan2((1.0 - WGS84_F) * math.sin(lat), math.cos(lat))
    sl = math.sin(lat)
    # Height along the normal, well conditioned at any latitude.
    h = p * math.cos(lat) + z * sl - WGS84_A * math.sqrt(1.0 - WGS84_E2 * sl * sl)
    return math.degrees(lat), math.degrees(lon), h


class LocalTangentPlane:
    """NED frame tangent to the WGS-84 ellipsoid at `home`."""

    def __init__(self, home: Home = DEFAULT_HOME) -> None:
        self.home = home
        self._origin = geodetic_to_ecef(home.lat_deg, home.lon_deg, home.alt_m)
        lat, lon = math.radians(home.lat_deg), math.radians(home.lon_deg)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        # Rows: north, east, down unit vectors in ECEF.
        self._ecef_to_ned = np.array([[-sl * co, -sl * so, cl],
                                      [-so, co, 0.0],
                                      [-cl * co, -cl * so, -sl]])

    def ned_to_geodetic(self, ned: np.ndarray) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m AMSL) of a point given in NED metres about home."""
        ecef = self._origin + self._ecef_to_ned.T @ np.asarray(ned, dtype=float)
        return ecef_to_geodetic(ecef)

    def geodetic_to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """NED metres about home of a geodetic point (alt m AMSL)."""
        return self._ecef_to_ned @ (geodetic_to_ecef(lat_deg, lon_deg, alt_m) - self._origin)
