"""NED about home <-> WGS-84: exact tangent plane, sub-millimetre both ways."""
from __future__ import annotations

import math

import numpy as np
import pytest

from octo_core.geodesy import (
    DEFAULT_HOME,
    WGS84_A,
    WGS84_E2,
    Home,
    LocalTangentPlane,
    ecef_to_geodetic,
    geodetic_to_ecef,
    parse_home,
)


@pytest.mark.parametrize("ned", [(0.0, 0.0, 0.0), (1e-3, -2e-3, 3e-3), (3000.0, -2000.0, -500.0),
                                 (-5000.0, 5000.0, 100.0), (12.5, 0.25, -5.0)])
def test_round_trip_is_sub_millimetre(ned):
    ltp = LocalTangentPlane()
    back = ltp.geodetic_to_ned(*ltp.ned_to_geodetic(np.array(ned)))
    assert np.max(np.abs(back - np.array(ned))) < 1e-6


def test_one_metre_north_and_east_match_the_local_radii():
    home = DEFAULT_HOME
    s = math.sin(math.radians(home.lat_deg))
    meridian = WGS84_A * (1 - WGS84_E2) / (1 - WGS84_E2 * s * s) ** 1.5
    prime = WGS84_A / math.sqrt(1 - WGS84_E2 * s * s)
    ltp = LocalTangentPlane(home)
    lat, lon, alt = ltp.ned_to_geodetic(np.array([1.0, 0.0, 0.0]))
    assert lat - home.lat_deg == pytest.approx(math.degrees(1.0 / (meridian + home.alt_m)), rel=1e-6)
    lat, lon, alt = ltp.ned_to_geodetic(np.array([0.0, 1.0, 0.0]))
    expected = math.degrees(1.0 / ((prime + home.alt_m) * math.cos(math.radians(home.lat_deg))))
    assert lon - home.lon_deg == pytest.approx(expected, rel=1e-6)
    assert alt == pytest.approx(home.alt_m, abs=1e-6)


def test_down_is_altitude_and_the_plane_leaves_the_ellipsoid():
    ltp = LocalTangentPlane()
    assert ltp.ned_to_geodetic(np.array([0.0, 0.0, -5.0]))[2] == pytest.approx(DEFAULT_HOME.alt_m + 5.0, abs=1e-6)
    # 3 km along the tangent plane the ellipsoid has fallen away by about d^2 / 2R = 0.7 m.
    alt = ltp.ned_to_geodetic(np.array([3000.0, 0.0, 0.0]))[2]
    assert alt - DEFAULT_HOME.alt_m == pytest.approx(3000.0**2 / (2 * 6.37e6), rel=0.02)


def test_ecef_inverse_at_high_latitude_and_altitude():
    for lat, lon, h in ((89.9, 10.0, 1000.0), (-45.0, -170.0, -50.0), (0.0, 0.0, 8000.0)):
        lat2, lon2, h2 = ecef_to_geodetic(geodetic_to_ecef(lat, lon, h))
        assert (lat2, lon2) == pytest.approx((lat, lon), abs=1e-10)
        assert h2 == pytest.approx(h, abs=1e-6)


def test_parse_home():
    assert parse_home("47.1, 8.5 ,400") == Home(47.1, 8.5, 400.0)
    for bad in ("47,8", "a,b,c", "95,8,0", "nan,8,0"):
        with pytest.raises(ValueError):
            parse_home(bad)
