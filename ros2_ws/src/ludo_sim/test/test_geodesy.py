"""ENU <-> WGS-84 conversion: round trips, known distances, bad origins."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ludo_sim.geodesy import (
    GeoOrigin,
    ecef_to_geodetic,
    enu_to_geodetic,
    geodetic_to_ecef,
    geodetic_to_enu,
)

ORIGIN = GeoOrigin(28.2, 112.95, 50.0)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-1000, 1000),
    st.floats(-1000, 1000),
    st.floats(-100, 500),
    st.floats(-80, 80),
    st.floats(-179, 179),
)
def test_enu_round_trip(x: float, y: float, z: float, lat0: float, lon0: float) -> None:
    origin = GeoOrigin(lat0, lon0, 30.0)
    lat, lon, alt = enu_to_geodetic(x, y, z, origin)
    bx, by, bz = geodetic_to_enu(lat, lon, alt, origin)
    assert max(abs(bx - x), abs(by - y), abs(bz - z)) < 1e-4


def test_origin_maps_to_zero_and_axes_point_the_right_way() -> None:
    assert geodetic_to_enu(ORIGIN.lat, ORIGIN.lon, ORIGIN.alt, ORIGIN) == pytest.approx(
        (0, 0, 0), abs=1e-6
    )
    lat_n, lon_n, _ = enu_to_geodetic(0.0, 100.0, 0.0, ORIGIN)
    lat_e, lon_e, _ = enu_to_geodetic(100.0, 0.0, 0.0, ORIGIN)
    assert lat_n > ORIGIN.lat and lon_n == pytest.approx(ORIGIN.lon, abs=1e-9)
    assert lon_e > ORIGIN.lon and lat_e == pytest.approx(ORIGIN.lat, abs=1e-6)
    # 100 m north is ~0.000903 deg of latitude at 28 deg (meridian radius ~6.38e6 m)
    assert (lat_n - ORIGIN.lat) == pytest.approx(100.0 / 110_800.0, rel=0.01)
    # east degrees shrink with cos(latitude)
    assert (lon_e - ORIGIN.lon) == pytest.approx(
        100.0 / (111_320.0 * math.cos(math.radians(28.2))), rel=0.01
    )


def test_ecef_known_point() -> None:
    x, y, z = geodetic_to_ecef(0.0, 0.0, 0.0)
    assert (x, y, z) == pytest.approx((6378137.0, 0.0, 0.0))
    assert ecef_to_geodetic(x, y, z) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)


@pytest.mark.parametrize(
    'bad', [dict(lat=91.0, lon=0.0), dict(lat=0.0, lon=181.0), dict(lat=math.nan, lon=0.0)]
)
def test_bad_origin_is_a_clear_error(bad: dict) -> None:
    with pytest.raises(ValueError, match='origin'):
        GeoOrigin(**bad)


def test_origin_from_dict_names_the_source() -> None:
    assert GeoOrigin.from_dict({'lat': 1, 'lon': 2}) == GeoOrigin(1.0, 2.0, 0.0)
    with pytest.raises(ValueError, match="origin.json: missing field 'lon'"):
        GeoOrigin.from_dict({'lat': 1}, source='origin.json')
