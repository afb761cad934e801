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

from ludo_bridge.bridge import BRIDGE_PARAMS, Bridge, BridgeConfig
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

USAGE = f"""usage: mavlink_bridge [-h] [--ros-args -p NAME:=VALUE ... | --params-file FILE]

Fly /ludo/policy/goal poses over MAVLink 2 (mission or guided) and publish /ludo/vehicle/state,
/ludo/uav/pose and /ludo/uav/fix from the vehicle's telemetry (see ludo_bridge/README.md).

{BRIDGE_PARAMS.usage()}
example:
  vehicle_emulator --port 14560 --speed-up 10 &
  mavlink_bridge --ros-args -p connection_url:=udpout:127.0.0.1:14560 -p fly_mode:=guided
"""


class BridgeShell:
    """ROS shell of ``Bridge`` (see the module docstring); ``MavlinkBridgeNode`` is this over
    rclpy's ``Node`` (``bridge_node_class``), so importing the module needs no rclpy."""

    def __init__(self, **node_kwargs: Any) -> None:
        from ludo_bridge.client import MavlinkClient, check_url, read_signing_key
        from ludo_msgs_py.node_main import declare

        super().__init__('mavlink_bridge', **node_kwargs)
        p = declare(self, BRIDGE_PARAMS)
        self.params = p
        check_url(p['connection_url'])
        origin = self._make_geometry(p)
        self._make_configs(p)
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
        self._create_endpoints(p)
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

    def _make_geometry(self, p: dict[str, Any]) -> Any:
        """The waypoint planner and the geofence (``self.planner``, ``self.fence``); returns the
        home origin."""
        from ludo_bridge.episode import dataset_origin
        from ludo_bridge.waypoint import Geofence, WaypointPlanner
        from ludo_sim.dataset import LudoDataset
        from ludo_sim.geodesy import GeoOrigin
        from ludo_sim.grid import PAPER_GRID

        grid = PAPER_GRID
        if p['data_root']:
            grid = LudoDataset.open(p['data_root']).grid  # the fence is this dataset's grid volume
        if p['data_root'] and p['env']:
            origin = dataset_origin(p['data_root'], p['env'])
        else:
            if len(p['origin']) != 3:
                raise ValueError(f'parameter origin: {list(p["origin"])} is not [lat, lon, alt]')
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
        return origin

    def _make_configs(self, p: dict[str, Any]) -> None:
        """The bridge's config and the link's timeouts (``self.config``, ``self.timeouts``)."""
        from ludo_bridge.client import Timeouts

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

    def _create_endpoints(self, p: dict[str, Any]) -> None:
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import NavSatFix
        from std_msgs.msg import String

        self.pub_state = self.create_publisher(
            String, VEHICLE_STATE.name, VEHICLE_STATE.qos_profile()
        )
        self.pub_pose = self.create_publisher(PoseStamped, UAV_POSE.name, UAV_POSE.qos_profile())
        self.pub_fix = self.create_publisher(NavSatFix, UAV_FIX.name, UAV_FIX.qos_profile())
        self.create_subscription(
            PoseStamped, POLICY_GOAL.name, self.on_goal, POLICY_GOAL.qos_profile()
        )
        self.create_subscription(
            String, POLICY_DECISION.name, self.on_decision, POLICY_DECISION.qos_profile()
        )
        self.create_timer(1.0 / float(p['state_rate_hz']), self.publish_state)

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
                    f'goal {tuple(round(v, 2) for v in goal)} reached in {result.seconds:.2f} s'
                )
            else:
                log.warning(f'goal {tuple(round(v, 2) for v in goal)} not flown: {result.reason}')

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


def bridge_node_class() -> type:
    """``BridgeShell`` over rclpy's ``Node`` (imports rclpy)."""
    from rclpy.node import Node

    return type('MavlinkBridgeNode', (BridgeShell, Node), {'__doc__': BridgeShell.__doc__})


def make_bridge_node(**node_kwargs: Any) -> Any:
    """A mavlink_bridge node (rclpy must be initialised); kwargs go to ``rclpy.node.Node``."""
    return bridge_node_class()(**node_kwargs)


def main(args: Sequence[str] | None = None) -> int:
    from ludo_bridge.waypoint import BridgeError
    from ludo_msgs_py.node_main import node_main

    return node_main(args, USAGE, make_bridge_node, 'mavlink_bridge', setup_errors=(BridgeError,))


if __name__ == '__main__':
    sys.exit(main())
