"""Waypoint maths: ENU <-> WGS-84 through the dataset geodesy,
camera aim, geofence, episode paths."""

from __future__ import annotations

import math

import pytest

from ludo_bridge.mission import (
    CMD_CONDITION_YAW,
    CMD_DO_CHANGE_SPEED,
    CMD_DO_GIMBAL_MANAGER_PITCHYAW,
    CMD_IMAGE_START_CAPTURE,
    CMD_NAV_WAYPOINT,
    build_mission,
    waypoints_from_items,
)
from ludo_bridge.waypoint import Geofence, GeofenceError, WaypointPlanner, episode_cells
from ludo_msgs_py.actions import to_flat
from ludo_sim.geodesy import WGS84_A, GeoOrigin
from ludo_sim.grid import PAPER_GRID

ORIGIN = GeoOrigin(28.2311, 113.0045, 52.5)


def _metres_between(lat1, lon1, lat2, lon2) -> float:
    """Great-circle distance on a sphere (independent of the geodesy under test)."""
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * WGS84_A * math.asin(math.sqrt(a))


@pytest.mark.parametrize(
    'origin', [ORIGIN, GeoOrigin(-33.86, 151.21, 5.0), GeoOrigin(64.1, -21.9, 120.0)]
)
def test_every_grid_cell_round_trips_to_the_centimetre(origin: GeoOrigin) -> None:
    planner = WaypointPlanner(origin)
    worst = 0.0
    for cell in PAPER_GRID.cells():
        x, y, z = PAPER_GRID.position(cell)
        wp = planner.waypoint(x, y, z)
        back = planner.enu(wp)
        worst = max(worst, math.dist(back, (x, y, z)))
    assert worst < 0.01


def test_waypoint_is_where_an_independent_estimate_puts_it() -> None:
    planner = WaypointPlanner(ORIGIN)
    wp = planner.waypoint(200.0, 0.0, 120.0)  # 200 m east at 120 m
    assert wp.latitude == pytest.approx(ORIGIN.lat, abs=1e-6)
    assert wp.longitude > ORIGIN.lon
    assert _metres_between(ORIGIN.lat, ORIGIN.lon, wp.latitude, wp.longitude) == pytest.approx(
        200.0, rel=5e-3
    )
    # relative altitude is the geodetic height difference: 120 m plus the curvature drop (~3 mm)
    assert wp.altitude_rel_m == pytest.approx(120.0 + 200.0**2 / (2 * 6.378e6), abs=5e-4)
    north = planner.waypoint(0.0, -200.0, 150.0)
    assert north.longitude == pytest.approx(ORIGIN.lon, abs=1e-9) and north.latitude < ORIGIN.lat


@pytest.mark.parametrize(
    'xy,heading',
    [
        ((0, -200), 0.0),
        ((-200, 0), 90.0),
        ((0, 200), 180.0),
        ((200, 0), 270.0),
        ((-120, -120), 45.0),
    ],
)
def test_heading_and_gimbal_aim_at_the_subregion_centre(xy, heading) -> None:
    wp = WaypointPlanner(ORIGIN).waypoint(xy[0], xy[1], 150.0)
    assert wp.heading_deg == pytest.approx(heading)
    assert wp.gimbal_pitch_deg == pytest.approx(-math.degrees(math.atan2(150.0, math.hypot(*xy))))
    over = WaypointPlanner(ORIGIN).waypoint(0.0, 0.0, 240.0)
    assert over.gimbal_pitch_deg == -90.0


def test_geofence_is_the_grid_volume_plus_margin() -> None:
    fence = Geofence(margin_m=5.0, max_altitude_m=260.0, max_speed_m_s=15.0)
    assert fence.box() == ((-205.0, 205.0), (-205.0, 205.0), (115.0, 245.0))
    for cell in PAPER_GRID.cells():
        assert fence.violation(*PAPER_GRID.position(cell), 8.0) is None
    for bad in [(205.1, 0, 150), (0, -210, 150), (0, 0, 114.9), (0, 0, 245.5), (math.nan, 0, 150)]:
        with pytest.raises(GeofenceError, match='geofence'):
            fence.check(*bad)
    assert 'speed' in fence.violation(0, 0, 150, 20.0)
    assert 'altitude' in Geofence(margin_m=50.0, max_altitude_m=250.0).violation(0, 0, 260.0)


def test_episode_cells_follow_the_action_space() -> None:
    acts = [
        to_flat('north', 2),
        to_flat('up', 1),
        to_flat('east', 3),
        to_flat('stop', 1),
        to_flat('west', 1),
    ]
    assert episode_cells([5, 5, 0], acts) == [(5, 5, 0), (5, 7, 0), (5, 7, 1), (8, 7, 1)]
    # a move out of the grid ends the path without a viewpoint
    assert episode_cells([9, 5, 0], [to_flat('east', 4)]) == [(9, 5, 0)]
    with pytest.raises(ValueError, match='not a cell'):
        episode_cells([11, 0, 0], [])


def test_mission_layout_and_read_back() -> None:
    planner = WaypointPlanner(ORIGIN, speed_m_s=7.5, hover_s=3.0)
    wps = [planner.waypoint_of_cell(c) for c in [(5, 5, 0), (5, 7, 0), (2, 7, 3)]]
    mission = build_mission(wps, planner.home, takeoff=True, rtl=True)
    # seq 0 = home, absolute altitude
    assert mission.items[0].seq == 0 and mission.items[0].z == ORIGIN.alt
    assert [it.seq for it in mission.items] == list(range(len(mission)))
    first = [it.command for it in mission.items[2:7]]
    assert first == [
        CMD_DO_CHANGE_SPEED,
        CMD_DO_GIMBAL_MANAGER_PITCHYAW,
        CMD_CONDITION_YAW,
        CMD_NAV_WAYPOINT,
        CMD_IMAGE_START_CAPTURE,
    ]
    assert [mission.items[s].command for s in mission.waypoint_seqs] == [CMD_NAV_WAYPOINT] * 3
    assert waypoints_from_items(mission.items) == wps
