"""mavlink_bridge over real DDS and real MAVLink: two processes plus this one.

``vehicle_emulator`` and ``mavlink_bridge`` (the installed console scripts) run as their own
processes; this process publishes goal poses on /ludo/policy/goal (plus a malformed one) and
reads /ludo/vehicle/state, /ludo/uav/pose and /ludo/uav/fix, as the replay sim's ``vehicle``
mode will. ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the per-run ROS_DOMAIN_ID come from the
root conftest and are inherited by the children.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from ludo_bridge.bridge import BRIDGE_PARAMS
from ludo_bridge.emulator import free_port
from ludo_bridge.waypoint import WaypointPlanner
from ludo_msgs_py.codecs import CameraPose, msg_to_fix, msg_to_pose, msg_to_record, pose_to_msg
from ludo_msgs_py.records import VehicleState
from ludo_msgs_py.topics import POLICY_GOAL, UAV_FIX, UAV_POSE, VEHICLE_STATE
from ludo_sim.geodesy import GeoOrigin, geodetic_to_enu
from ludo_sim.grid import PAPER_GRID

BIN = Path(sys.executable).parent
CONFIG = Path(__file__).resolve().parents[1] / 'ros2_ws/src/ludo_bridge/config/mavlink_bridge.yaml'
HOME = GeoOrigin(28.2311, 113.0045, 52.5)


def test_yaml_defaults_are_the_declared_parameters() -> None:
    params = yaml.safe_load(CONFIG.read_text())['mavlink_bridge']['ros__parameters']
    assert params == BRIDGE_PARAMS.defaults()


def test_help_needs_no_rclpy() -> None:
    for exe, word in (
        ('mavlink_bridge', 'usage: mavlink_bridge'),
        ('vehicle_emulator', 'usage: vehicle_emulator'),
    ):
        proc = subprocess.run(
            [str(BIN / exe), '--help'], capture_output=True, text=True, timeout=30
        )
        assert proc.returncode == 0 and word in proc.stdout


@pytest.mark.slow
@pytest.mark.ros
@pytest.mark.parametrize('fly_mode', ['mission', 'guided'])
def test_goal_pose_is_flown_and_reported(ros_node, stop_process, fly_mode: str) -> None:
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import NavSatFix
    from std_msgs.msg import String

    port = free_port()
    home = f'{HOME.lat},{HOME.lon},{HOME.alt}'
    emu = subprocess.Popen(
        [
            str(BIN / 'vehicle_emulator'),
            '--port',
            str(port),
            '--speed-up',
            '20',
            '--home',
            home,
            '--ekf-delay',
            '1.0',
            '--junk-every',
            '5',
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    bridge = subprocess.Popen(
        [
            str(BIN / 'mavlink_bridge'),
            '--ros-args',
            '--params-file',
            str(CONFIG),
            '-p',
            f'connection_url:=udpout:127.0.0.1:{port}',
            '-p',
            f'fly_mode:={fly_mode}',
            '-p',
            f'origin:=[{HOME.lat}, {HOME.lon}, {HOME.alt}]',
            '-p',
            'state_rate_hz:=10.0',
            '-p',
            'hover_s:=0.5',
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    states: list[VehicleState] = []
    poses, fixes = [], []
    ros_node.create_subscription(
        String,
        VEHICLE_STATE.name,
        lambda m: states.append(msg_to_record(m, VehicleState)),
        VEHICLE_STATE.qos_profile(),
    )
    ros_node.create_subscription(
        PoseStamped, UAV_POSE.name, lambda m: poses.append(msg_to_pose(m)), UAV_POSE.qos_profile()
    )
    ros_node.create_subscription(
        NavSatFix, UAV_FIX.name, lambda m: fixes.append(msg_to_fix(m)), UAV_FIX.qos_profile()
    )
    pub = ros_node.create_publisher(PoseStamped, POLICY_GOAL.name, POLICY_GOAL.qos_profile())
    executor = SingleThreadedExecutor(context=ros_node.context)
    executor.add_node(ros_node)

    def spin_until(done, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not done() and time.monotonic() < deadline and bridge.poll() is None:
            executor.spin_once(timeout_sec=0.05)
        return done()

    cells = [(5, 5, 0), (5, 7, 1), (3, 7, 1)]
    try:
        assert spin_until(lambda: bool(states) and pub.get_subscription_count() > 0, 30.0), (
            'bridge not up'
        )
        bad = pose_to_msg(CameraPose(0.0, 0.0, 150.0, 0.0, -90.0), 0, 'wrong_frame')
        pub.publish(bad)  # dropped and counted, the node keeps running
        for cell in cells:
            goal = PAPER_GRID.position(cell)
            pub.publish(pose_to_msg(CameraPose(*goal, 0.0, -90.0), 0, POLICY_GOAL.frame_id))

            def reached() -> bool:
                s = states[-1]
                return (
                    s.mission_reached == s.mission_current != -1
                    and math.dist(s.position_enu, goal) < 1.0
                    and PAPER_GRID.nearest_cell(*s.position_enu) == cell
                )

            assert spin_until(reached, 30.0), f'{cell} not reached; last state {states[-1]}'
        n_pose, n_fix = len(poses), len(fixes)
        # telemetry after arrival
        spin_until(lambda: len(poses) > n_pose + 2 and len(fixes) > n_fix + 2, 5.0)
    finally:
        executor.remove_node(ros_node)
        executor.shutdown()
        b_out, b_err = stop_process(bridge)
        e_out, e_err = stop_process(emu)
    last = states[-1]
    assert last.armed and last.mode == ('mission' if fly_mode == 'mission' else 'guided')
    wp = WaypointPlanner(HOME).waypoint(*PAPER_GRID.position(cells[-1]))
    assert last.heading_deg == pytest.approx(wp.heading_deg, abs=0.01)
    assert last.gimbal_pitch_deg == pytest.approx(wp.gimbal_pitch_deg)
    assert math.dist(poses[-1].position, PAPER_GRID.position(cells[-1])) < 1.0
    assert poses[-1].azimuth_deg == pytest.approx(wp.heading_deg, abs=0.01)
    fx = fixes[-1]
    assert (
        math.dist(
            geodetic_to_enu(fx.latitude, fx.longitude, fx.altitude, HOME),
            PAPER_GRID.position(cells[-1]),
        )
        < 1.0
    )
    assert 'dropped malformed goal (1 so far)' in b_err, b_err
    assert 'goals 3: reached 3' in b_err, b_err
    assert bridge.returncode == 0 and emu.returncode == 0, (b_err, e_err)
