"""mavlink_bridge: the ROS shell around ``ludo_bridge.bridge`` (goals in, vehicle telemetry out).

Subscribes ``/ludo/policy/goal`` (PoseStamped in ``ludo_map``) and ``/ludo/policy/decision``
(PolicyDecision JSON); publishes ``/ludo/vehicle/state`` (VehicleState JSON), ``/ludo/uav/pose``
and ``/ludo/uav/fix`` from the vehicle's telemetry. The MAVLink link runs in one worker thread
(the core blocks while a goal is flown); ROS callbacks only queue goals, and a timer publishes
the latest state. Malformed input is dropped, counted and logged; the node keeps running.
"""

from __future__ import annotations

import math
import queue
import sys
import threading
from collections.abc import Sequence
from typing import Any

USAGE = """usage: mavlink_bridge [-h] [--ros-args -p NAME:=VALUE ... | --params-file FILE]

Fly /ludo/policy/goal poses over MAVLink 2 (mission or guided) and publish /ludo/vehicle/state,
/ludo/uav/pose and /ludo/uav/fix from the vehicle's telemetry. Parameters and their defaults:
ludo_bridge/config/mavlink_bridge.yaml (see ludo_bridge/README.md).

example:
  vehicle_emulator --port 14560 --speed-up 10 &
  mavlink_bridge --ros-args -p connection_url:=udpout:127.0.0.1:14560 -p fly_mode:=guided
"""

# name -> (default, description); the YAML under config/ carries the same defaults.
PARAMETERS: dict[str, tuple[Any, str]] = {
    'connection_url': (
        'udpout:127.0.0.1:14560',
        'udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT',
    ),
    'fly_mode': (
        'mission',
        'mission (upload + AUTO) or guided (ArduPilot GUIDED targets; PX4 OFFBOARD setpoints)',
    ),
    'origin': ([28.22, 112.99, 45.0], 'home = environment origin [lat, lon, alt AMSL]'),
    'data_root': (
        '',
        'dataset root: the geofence uses its grid; with env, its origin.json overrides origin',
    ),
    'env': ('', 'environment id (e.g. 3-1-4) whose origin is read from data_root'),
    'speed_m_s': (8.0, 'cruise speed of each waypoint'),
    'hover_s': (2.0, 'hover time at each waypoint'),
    'take_photo': (True, 'take a photo at each waypoint'),
    'gimbal': (
        'pitchyaw',
        'gimbal command: pitchyaw (DO_GIMBAL_MANAGER_PITCHYAW) or mount (DO_MOUNT_CONTROL)',
    ),
    'geofence_margin_m': (5.0, 'margin around the grid volume that is still allowed'),
    'max_altitude_m': (260.0, 'no waypoint above this relative altitude'),
    'max_speed_m_s': (15.0, 'no waypoint faster than this'),
    'reach_tolerance_m': (1.0, 'a goal is reached within this distance'),
    'reach_timeout_s': (120.0, 'give a goal up after this long'),
    'telemetry_hz': (10.0, 'GLOBAL_POSITION_INT rate asked with SET_MESSAGE_INTERVAL'),
    'state_rate_hz': (5.0, 'rate of /ludo/vehicle/state, /ludo/uav/pose, /ludo/uav/fix'),
    'connect_timeout_s': (30.0, 'wait this long for the first heartbeat'),
    'heartbeat_timeout_s': (3.0, 'a heartbeat older than this is a lost link (hold)'),
    'command_timeout_s': (1.0, 'COMMAND_ACK timeout per attempt'),
    'command_retries': (3, 'retries of a command without ACK'),
    'mission_item_timeout_s': (1.0, 'mission protocol timeout per step'),
    'mission_retries': (5, 're-sends per mission step'),
    'arm_attempts': (8, 'arming attempts (back-off between them)'),
    'mode_guided': (
        '',
        'take-off/hold mode name; empty: the autopilot\'s (ArduPilot GUIDED, PX4 LOITER)',
    ),
    'mode_auto': ('', 'mission mode name; empty: the autopilot\'s (ArduPilot AUTO, PX4 MISSION)'),
    'mode_hold': ('', 'hold mode name; empty: the autopilot\'s (ArduPilot LOITER, PX4 LOITER)'),
    'setpoint_hz': (20.0, 'PX4 OFFBOARD position setpoint stream rate (10..50 Hz)'),
    'signing_key_file': (
        '',
        'MAVLink 2 signing key file (32 bytes, 64 hex digits or a passphrase)',
    ),
}


def _node_class() -> type:
    """The Node subclass, defined on demand so that importing this module needs no rclpy."""
    from geometry_msgs.msg import PoseStamped
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.node import Node
    from sensor_msgs.msg import NavSatFix
    from std_msgs.msg import String

    from ludo_bridge.bridge import FLY_MODES, Bridge, BridgeConfig
    from ludo_bridge.client import MavlinkClient, Timeouts, check_url, read_signing_key
    from ludo_bridge.episode import dataset_origin
    from ludo_bridge.mission import GIMBAL_COMMANDS
    from ludo_bridge.waypoint import Geofence, WaypointPlanner
    from ludo_msgs_py.codecs import (
        CameraPose,
        GeoFix,
        RecordDecoder,
        fix_to_msg,
        pose_to_msg,
        record_to_msg,
    )
    from ludo_msgs_py.topics import (
        FRAME_MAP,
        POLICY_DECISION,
        POLICY_GOAL,
        UAV_FIX,
        UAV_POSE,
        VEHICLE_STATE,
    )
    from ludo_sim.dataset import LudoDataset
    from ludo_sim.geodesy import GeoOrigin
    from ludo_sim.grid import PAPER_GRID

    class MavlinkBridgeNode(Node):
        def __init__(self, **node_kwargs: Any) -> None:
            super().__init__('mavlink_bridge', **node_kwargs)
            p = {
                name: self.declare_parameter(
                    name, default, ParameterDescriptor(description=doc, read_only=True)
                ).value
                for name, (default, doc) in PARAMETERS.items()
            }
            self.params = p
            check_url(p['connection_url'])
            if p['fly_mode'] not in FLY_MODES:
                raise ValueError(
                    f'parameter fly_mode: {p["fly_mode"]!r} is not one of {", ".join(FLY_MODES)}'
                )
            if p['gimbal'] not in GIMBAL_COMMANDS:
                raise ValueError(
                    f'parameter gimbal: {p["gimbal"]!r} is not one of {", ".join(GIMBAL_COMMANDS)}'
                )
            if p['state_rate_hz'] <= 0:
                raise ValueError(f'parameter state_rate_hz: {p["state_rate_hz"]} must be > 0')
            grid = PAPER_GRID
            if p['data_root']:
                grid = LudoDataset.open(
                    p['data_root']
                ).grid  # the fence is this dataset's grid volume
            if p['data_root'] and p['env']:
                origin = dataset_origin(p['data_root'], p['env'])
            else:
                if len(p['origin']) != 3:
                    raise ValueError(
                        f'parameter origin: {list(p["origin"])} is not [lat, lon, alt]'
                    )
                origin = GeoOrigin(*(float(v) for v in p['origin']))
            self.planner = WaypointPlanner(
                origin,
                grid,
                speed_m_s=float(p['speed_m_s']),
                hover_s=float(p['hover_s']),
                take_photo=bool(p['take_photo']),
            )
            self.fence = Geofence(
                grid,
                margin_m=float(p['geofence_margin_m']),
                max_altitude_m=float(p['max_altitude_m']),
                max_speed_m_s=float(p['max_speed_m_s']),
            )
            self.config = BridgeConfig(
                p['fly_mode'],
                float(p['reach_tolerance_m']),
                float(p['reach_timeout_s']),
                float(p['telemetry_hz']),
                p['mode_guided'],
                p['mode_auto'],
                p['mode_hold'],
                p['gimbal'],
                float(p['setpoint_hz']),
            )
            self.timeouts = Timeouts(
                connect_s=float(p['connect_timeout_s']),
                heartbeat_timeout_s=float(p['heartbeat_timeout_s']),
                command_s=float(p['command_timeout_s']),
                command_retries=int(p['command_retries']),
                mission_item_s=float(p['mission_item_timeout_s']),
                mission_retries=int(p['mission_retries']),
                arm_attempts=int(p['arm_attempts']),
            )
            self.signing_key = (
                read_signing_key(p['signing_key_file']) if p['signing_key_file'] else None
            )
            log = self.get_logger()
            self.decode_decision = RecordDecoder(POLICY_DECISION, on_error=log.warning)
            self.malformed_goals = 0
            self.goals: queue.Queue = queue.Queue()
            self.bridge: Bridge | None = None
            self.results: list[Any] = []
            self.last_decision = None
            self.pub_state = self.create_publisher(
                String, VEHICLE_STATE.name, VEHICLE_STATE.qos_profile()
            )
            self.pub_pose = self.create_publisher(
                PoseStamped, UAV_POSE.name, UAV_POSE.qos_profile()
            )
            self.pub_fix = self.create_publisher(NavSatFix, UAV_FIX.name, UAV_FIX.qos_profile())
            self.create_subscription(
                PoseStamped, POLICY_GOAL.name, self.on_goal, POLICY_GOAL.qos_profile()
            )
            self.create_subscription(
                String, POLICY_DECISION.name, self.on_decision, POLICY_DECISION.qos_profile()
            )
            self.create_timer(1.0 / float(p['state_rate_hz']), self.publish_state)
            self._publish_now = threading.Event()
            self._stop = threading.Event()
            self._make_client = lambda: MavlinkClient(
                p['connection_url'], self.timeouts, log=log.info, signing_key=self.signing_key
            )
            self._frame_map = FRAME_MAP
            self._codecs = (CameraPose, GeoFix, fix_to_msg, pose_to_msg, record_to_msg)
            self.worker = threading.Thread(target=self.run_link, name='mavlink-link', daemon=True)
            self.worker.start()
            log.info(
                f'mavlink_bridge: {p["connection_url"]}, {p["fly_mode"]} mode, home '
                f'{origin.lat:.7f},{origin.lon:.7f},{origin.alt:.2f}, geofence {self.fence.box()}'
            )

        # --- ROS side ------------------------------------------------------------------------
        def on_goal(self, msg: Any) -> None:
            p = msg.pose.position
            values = (p.x, p.y, p.z)
            if msg.header.frame_id != self._frame_map or not all(math.isfinite(v) for v in values):
                self.malformed_goals += 1
                self.get_logger().warning(
                    f'dropped malformed goal ({self.malformed_goals} so far): frame '
                    f'{msg.header.frame_id!r}, position {values} '
                    f'(expected finite metres in {self._frame_map})'
                )
                return
            self.goals.put(values)

        def on_decision(self, msg: Any) -> None:
            record = self.decode_decision(msg)
            if record is not None:
                self.last_decision = record

        def publish_state(self) -> None:
            bridge = self.bridge
            if bridge is None:
                return
            CameraPose, GeoFix, fix_to_msg, pose_to_msg, record_to_msg = self._codecs
            stamp = self.get_clock().now().nanoseconds
            try:
                state = bridge.state(stamp)
            except ValueError as exc:  # telemetry that does not make a valid record
                self.get_logger().warning(f'vehicle state not published: {exc}')
                return
            if state is None:
                return
            self.pub_state.publish(record_to_msg(state))
            x, y, z = state.position_enu
            self.pub_pose.publish(
                pose_to_msg(
                    CameraPose(x, y, z, state.heading_deg, state.gimbal_pitch_deg),
                    stamp,
                    UAV_POSE.frame_id,
                )
            )
            tel = bridge.client.tel
            if tel.alt_amsl is not None:
                self.pub_fix.publish(
                    fix_to_msg(GeoFix(tel.lat, tel.lon, tel.alt_amsl), stamp, UAV_FIX.frame_id)
                )

        # --- link side (worker thread) -------------------------------------------------------
        def run_link(self) -> None:
            log = self.get_logger()
            while not self._stop.is_set() and self.bridge is None:
                client = None
                try:
                    client = self._make_client()
                    bridge = Bridge(client, self.planner, self.fence, self.config, log=log.info)
                    bridge.start()
                    self.bridge = bridge
                except Exception as exc:  # noqa: BLE001 - the link must keep trying, and say why
                    log.error(f'cannot start the MAVLink link: {exc}; retrying')
                    if client is not None:
                        client.close()
                    self._stop.wait(1.0)
            while not self._stop.is_set():
                try:
                    goal = self.goals.get(timeout=0.02)
                except queue.Empty:
                    self.bridge.service(0.02)
                    continue
                result = self.bridge.fly_to(*goal)
                self.results.append(result)
                if result.reached:
                    log.info(
                        f'goal {tuple(round(v, 2) for v in goal)} '
                        f'reached in {result.seconds:.2f} s'
                    )
                else:
                    log.warning(
                        f'goal {tuple(round(v, 2) for v in goal)} not flown: {result.reason}'
                    )

        def summary(self) -> str:
            if self.bridge is None:
                return 'no link'
            c = self.bridge.counters
            return (
                f'goals {c.goals}: reached {c.reached}, failed {c.failed}, geofence refused '
                f'{c.geofence_refused}, refused for link loss {c.link_refused}; malformed '
                f'goals {self.malformed_goals}, malformed decisions '
                f'{self.decode_decision.malformed}; link {self.bridge.client.counters}'
            )

        def close(self, reason: str) -> None:
            self._stop.set()
            self.worker.join(timeout=5)
            if self.bridge is not None:
                self.bridge.close()  # PX4 OFFBOARD: hold before the setpoints stop

    return MavlinkBridgeNode


def make_bridge_node(**node_kwargs: Any) -> Any:
    """A mavlink_bridge node (rclpy must be initialised); kwargs go to ``rclpy.node.Node``."""
    return _node_class()(**node_kwargs)


def main(args: Sequence[str] | None = None) -> int:
    from ludo_bridge.waypoint import BridgeError
    from ludo_msgs_py.node_main import node_main

    return node_main(args, USAGE, make_bridge_node, 'mavlink_bridge', setup_errors=(BridgeError,))


if __name__ == '__main__':
    sys.exit(main())
