"""replay_sim: the dataset replayed as ROS 2 sensor topics, decisions applied by the AOD rules.

A thin shell around ``ludo_sim.replay.ReplayCore``: callbacks decode, call the core, encode and
publish. Each observation is published on the contract topics with one header stamp: image,
target box, UAV pose, NavSatFix, semantic mask (``/ludo/camera/mask``, mono8), and the latched
camera_info. A ``PolicyDecision`` for that stamp is applied with ``Dynamics.transition``; at an
episode's end the perception result of the final view decides recognition and the
``EpisodeResult`` is published.

Start: the first observation goes out once the graph is wired (observation subscribers,
decision and perception publishers, result subscribers as the parameters require) and its
matched endpoints have not changed for ``GRAPH_SETTLE_S`` (a node's subscriptions are matched
one by one), checked on the graph, never by sleeping. ``motion:=vehicle`` waits for
``/ludo/vehicle/state`` to reach the decided cell (snapped to the grid) and ends the episode as
a failure after ``vehicle_timeout_s``.

Resend: an observation whose decision (or, for a final view, classification) has not come
``resend_after_s`` after it was published is published again, with the same stamp. A reader that
lost some of its messages (a full queue under load) completes the set; one that had it all
drops the copy as late (``ExactTimeSynchronizer``: one callback per stamp), so perception
classifies and the policy decides each observation once.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import Any

from ludo_msgs_py import codecs
from ludo_msgs_py.codecs import CameraPose, GeoFix, Intrinsics, RecordDecoder
from ludo_msgs_py.topics import (
    CAMERA_IMAGE,
    CAMERA_INFO,
    CAMERA_MASK,
    CAMERA_PANORAMA,
    CAMERA_SLICE_INFO,
    EPISODE_RESULT,
    PERCEPTION_RESULT,
    POLICY_DECISION,
    TARGET_BOX,
    UAV_FIX,
    UAV_POSE,
    VEHICLE_STATE,
)
from ludo_sim import replay
from ludo_sim.replay import REPLAY_PARAMS

USAGE = f"""usage: replay_sim [-h] [--ros-args -p NAME:=VALUE ... | --params-file FILE]

Replay a LUDO dataset as the ROS 2 observation topics and apply the policy's decisions with the
AOD environment's rules (the evaluation episodes of `ludo policy eval`, same seed = same episodes).

{REPLAY_PARAMS.usage()}
example:
  replay_sim --ros-args -p artifacts:=ART -p data:=ROOT -p part:=test -p episodes:=20
"""

NODE_NAME = 'replay_sim'
# the first observation waits until the matched endpoints have not changed for this long: a
# node's subscriptions are discovered one by one, and a reader whose image subscription was
# matched but whose box or pose one was not yet would lose the first observation (then only
# the resend, resend_after_s later, completes it: a 2 s first decision, seen 2 in ~40 runs)
GRAPH_SETTLE_S = 0.15


class ReplayShell:
    """ROS shell of ``ReplayCore`` (see the module docstring); ``ReplayNode`` is this over
    rclpy's ``Node`` (``replay_node_class``), so importing the module needs no rclpy."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        p = self._declare_parameters()
        self.params = p
        self._load_core(p)
        self._init_state()
        self._create_endpoints(p)
        period = 1.0 / p['rate_hz'] if p['rate_hz'] > 0 else 0.02
        self.timer = self.create_timer(period, self.on_timer)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.get_logger().info(
            f'{self.core.num_episodes} episodes over {self.core.tables.num_envs} environments '
            f'({"dataset " + p["data"] if p["data"] else "stand-in frames"}), motion '
            f'{p["motion"]}, seed {p["seed"]}; waiting for the graph'
        )

    def _load_core(self, p: dict[str, Any]) -> None:
        """The tables, the episode schedule, the core and the frame source."""
        self.get_logger().info(
            f'loading tables ({p["tables"] or p["artifacts"]}, split {p["split"]} {p["part"]})'
        )
        plan = replay.episode_plan(p)
        tables = plan.tables
        self.core = replay.ReplayCore(tables, plan.config, plan.envs, plan.starts, plan.dynamics)
        if p['data']:
            self.get_logger().info(
                f'indexing the dataset {p["data"]} (the first time takes a while)'
            )
        self.full_frames = p['boxes'] == 'detector'
        if self.full_frames and not p['data']:
            raise replay.ReplayError(
                'parameter boxes: detector needs the dataset (data) for the full frames'
            )
        self.frames = (
            replay.DatasetFrames(p['data'], tables, full_frames=self.full_frames)
            if p['data']
            else replay.TableFrames(tables)
        )

    def _init_state(self) -> None:
        self.drops = replay.DropCounter(self.get_logger().warning)
        self.done = False
        self.exit_status = 0
        self.started = False
        self.policy_name = self.params['policy_name'] or ''
        self.last_stamp = 0
        self.last_publish = 0.0
        self.last_request: Any = None  # the observation published last (for a resend)
        self._wiring: tuple[int, ...] = ()  # matched endpoint counts, and since when
        self._wiring_since = 0.0
        self.resends = 0
        self.want_publish = False  # an observation is due (rate-limited)
        self.result_deadline: float | None = None
        self.arrival: tuple[int, float] | None = None  # (view, deadline) in vehicle mode
        self.info_size: tuple[int, int] | None = None
        self.rows: list[dict[str, Any]] = []

    def _create_endpoints(self, p: dict[str, Any]) -> None:
        from std_msgs.msg import String

        self.pubs = {
            row.name: self.create_publisher(row.message_class(), row.name, row.qos_profile())
            for row in (
                CAMERA_IMAGE,
                CAMERA_INFO,
                *(() if self.full_frames else (TARGET_BOX,)),
                UAV_POSE,
                UAV_FIX,
                CAMERA_MASK,
                EPISODE_RESULT,
                *((CAMERA_PANORAMA, CAMERA_SLICE_INFO) if self.full_frames else ()),
            )
        }
        self.decode_decision = RecordDecoder(POLICY_DECISION)
        self.decode_result = RecordDecoder(PERCEPTION_RESULT)
        self.decision_sub = self.create_subscription(
            String, POLICY_DECISION.name, self.on_decision, POLICY_DECISION.qos_profile()
        )
        self.result_sub = self.create_subscription(
            String,
            PERCEPTION_RESULT.name,
            self.on_classification,
            PERCEPTION_RESULT.qos_profile(),
        )
        self.decode_vehicle = None
        if p['motion'] == 'vehicle':
            self.decode_vehicle = RecordDecoder(VEHICLE_STATE)
            self.vehicle_sub = self.create_subscription(
                String, VEHICLE_STATE.name, self.on_vehicle, VEHICLE_STATE.qos_profile()
            )

    # ------------------------------------------------------------ parameters
    def _declare_parameters(self) -> dict[str, Any]:
        from ludo_msgs_py.node_main import declare

        return declare(self, REPLAY_PARAMS)

    def on_set_parameters(self, params: list[Any]) -> Any:
        from rcl_interfaces.msg import SetParametersResult

        from ludo_msgs_py.node_main import refuse_invalid

        refused = refuse_invalid(params, REPLAY_PARAMS)
        if refused is not None:
            return refused
        for q in params:
            self.params[q.name] = q.value
            if q.name == 'rate_hz':
                self.timer.cancel()
                self.timer = self.create_timer(
                    1.0 / q.value if q.value > 0 else 0.02, self.on_timer
                )
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------ readiness
    def graph_ready(self) -> bool:
        """The graph is wired (see the module docstring) and has been stable for
        GRAPH_SETTLE_S."""
        wiring = (
            *(pub.get_subscription_count() for pub in self.pubs.values()),
            self.decision_sub.get_publisher_count(),
            self.result_sub.get_publisher_count(),
        )
        now = time.monotonic()
        if wiring != self._wiring:
            self._wiring, self._wiring_since = wiring, now
        return self._wired() and now - self._wiring_since >= GRAPH_SETTLE_S

    def _wired(self) -> bool:
        p = self.params
        image = self.pubs[CAMERA_IMAGE.name]
        return (
            image.get_subscription_count() >= p['min_observation_subscribers']
            and self.pubs[EPISODE_RESULT.name].get_subscription_count()
            >= p['min_result_subscribers']
            and self.decision_sub.get_publisher_count() >= 1
            and self.result_sub.get_publisher_count() >= 1
            and (not self.full_frames or self._full_frame_readers())
            and (self.decode_vehicle is None or self.vehicle_sub.get_publisher_count() >= 1)
        )

    def _full_frame_readers(self) -> bool:
        """``boxes:=detector``: the detection node (+ the listeners, who read the image too)
        reads the full frame and the patch camera."""
        want = max(1, self.params['min_observation_subscribers'] - 1)
        return all(
            self.pubs[row.name].get_subscription_count() >= want
            for row in (CAMERA_PANORAMA, CAMERA_SLICE_INFO)
        )

    def on_timer(self) -> None:
        now = time.monotonic()
        if not self.started:
            if not self.graph_ready():
                return
            self.started = True
            self.get_logger().info('graph ready: starting episodes')
            self.want_publish = True
        if self.result_deadline is not None and now > self.result_deadline:
            self.get_logger().error(
                f'episode {self.core.episode.index}: no perception result for the final '
                f'view within {self.params["result_timeout_s"]} s; episode failed'
            )
            self._finish('perception timeout')
        if self.arrival is not None and now > self.arrival[1]:
            cell = self.core.tables.grid.cell_of_index(self.arrival[0])
            self.get_logger().error(
                f'episode {self.core.episode.index}: the vehicle did not reach cell '
                f'{list(cell)} within {self.params["vehicle_timeout_s"]} s; episode failed'
            )
            self.arrival = None
            self._finish('vehicle timeout')
        self._maybe_resend(now)
        self.pump(from_timer=True)

    def _maybe_resend(self, now: float) -> None:
        """Publish the unanswered observation again (same stamp; see the module docstring)."""
        after = self.params['resend_after_s']
        request, ep = self.last_request, self.core.episode
        if after <= 0 or request is None or ep is None or now - self.last_publish < after:
            return
        waiting = (
            ep.observation_stamp == request.stamp_ns
            if not ep.terminated
            else ep.final_stamp == request.stamp_ns and not self.core.ready()
        )
        if not waiting:
            return
        self.resends += 1
        if self.resends <= 3 or self.resends % 100 == 0:
            self.get_logger().warning(
                f'episode {ep.index}: no answer to observation {request.stamp_ns} after '
                f'{now - self.last_publish:.1f} s; publishing it again ({self.resends} so far)'
            )
        self._publish(request)

    # ------------------------------------------------------------ publishing
    def pump(self, from_timer: bool = False) -> None:
        """Publish the due observation (rate-limited: only from the timer when rate_hz > 0)."""
        if not self.want_publish or self.arrival is not None or self.done:
            return
        if self.params['rate_hz'] > 0 and not from_timer:
            return
        stamp = max(self.get_clock().now().nanoseconds, self.last_stamp + 1)
        request = self.core.next_request(stamp)
        self.want_publish = False
        if request is None:
            if self.core.awaiting == 'done':
                self._all_done()
            return
        self.last_stamp = stamp
        self.last_request = request
        self._publish(request)
        if request.final:
            self.result_deadline = time.monotonic() + self.params['result_timeout_s']

    def _publish(self, request: Any) -> None:
        frame = replay.resized(
            self.frames.frame(request.env_index, request.view), self.params['slice_size']
        )
        s = request.stamp_ns
        if frame.size != self.info_size:
            w, h = frame.size
            fx, fy, cx, cy = replay.nominal_intrinsics(w, h)
            self.pubs[CAMERA_INFO.name].publish(
                codecs.intrinsics_to_camera_info(
                    Intrinsics(w, h, fx, fy, cx, cy), s, CAMERA_INFO.frame_id
                )
            )
            self.info_size = frame.size
        x, y, z = frame.position
        pubs = self.pubs
        if self.full_frames:  # the detection node publishes the box
            self._publish_full_frame(frame, s)
        else:
            pubs[TARGET_BOX.name].publish(codecs.box_to_polygon(frame.box, s, TARGET_BOX.frame_id))
        pubs[UAV_POSE.name].publish(
            codecs.pose_to_msg(
                CameraPose(x, y, z, frame.azimuth_deg, frame.pitch_deg), s, UAV_POSE.frame_id
            )
        )
        if frame.geo is not None:
            pubs[UAV_FIX.name].publish(codecs.fix_to_msg(GeoFix(*frame.geo), s, UAV_FIX.frame_id))
        if frame.mask is not None:
            pubs[CAMERA_MASK.name].publish(
                codecs.image_to_msg(frame.mask, 'mono8', s, CAMERA_MASK.frame_id)
            )
        pubs[CAMERA_IMAGE.name].publish(
            codecs.image_to_msg(frame.image, 'rgb8', s, CAMERA_IMAGE.frame_id)
        )
        self.last_publish = time.monotonic()

    def _publish_full_frame(self, frame: Any, s: int) -> None:
        """``boxes:=detector``: the full frame and the patch camera instead of the box."""
        w, h = frame.size
        f, cx, cy = frame.patch
        self.pubs[CAMERA_SLICE_INFO.name].publish(
            codecs.intrinsics_to_camera_info(
                Intrinsics(w, h, f, f, cx, cy), s, CAMERA_SLICE_INFO.frame_id
            )
        )
        self.pubs[CAMERA_PANORAMA.name].publish(
            codecs.image_to_msg(frame.panorama, 'rgb8', s, CAMERA_PANORAMA.frame_id)
        )

    # ------------------------------------------------------------ inputs
    def on_decision(self, msg: Any) -> None:
        decision = self.decode_decision(msg)
        if decision is None:
            self.drops(POLICY_DECISION.name, 'malformed', self.decode_decision.last_error or '')
            return
        try:
            step = self.core.apply(decision)
        except replay.Unsynchronised as exc:
            self.drops(POLICY_DECISION.name, 'unsynchronised', str(exc))
            return
        if not self.policy_name:
            self.policy_name = decision.policy
        if step.kind == 'result':
            self.result_deadline = time.monotonic() + self.params['result_timeout_s']
            self._maybe_finish()
            return
        if self.decode_vehicle is not None and not decision.is_stop:
            self.arrival = (step.view, time.monotonic() + self.params['vehicle_timeout_s'])
            return
        self.want_publish = True
        self.pump()

    def on_classification(self, msg: Any) -> None:
        result = self.decode_result(msg)
        if result is None:
            self.drops(PERCEPTION_RESULT.name, 'malformed', self.decode_result.last_error or '')
            return
        if self.core.offer_classification(result):
            self._maybe_finish()

    def on_vehicle(self, msg: Any) -> None:
        state = self.decode_vehicle(msg)
        if state is None:
            self.drops(VEHICLE_STATE.name, 'malformed', self.decode_vehicle.last_error or '')
            return
        if self.arrival is None:
            return
        if replay.arrived(
            self.core.tables.grid,
            self.arrival[0],
            state.position_enu,
            self.params['arrive_tolerance_m'],
        ):
            self.arrival = None
            self.want_publish = True
            self.pump()

    # ------------------------------------------------------------ episode end
    def _maybe_finish(self) -> None:
        if self.core.ready():
            self._finish(None)

    def _finish(self, failure: str | None) -> None:
        self.result_deadline = None
        finished = self.core.finish(self.policy_name or 'unknown', failure)
        self.rows.append(finished.row)
        self.pubs[EPISODE_RESULT.name].publish(codecs.record_to_msg(finished.result))
        r = finished.result
        self.get_logger().debug(
            f'episode {r.episode} {r.env_id}/{r.target_id}: {r.steps} steps, '
            f'recognised {r.recognised}, return {r.episode_return:.3f}'
        )
        self.want_publish = True
        self.pump()

    def _all_done(self) -> None:
        if self.started and not getattr(self, '_announced', False):
            self._announced = True
            self.get_logger().info(f'all {self.core.num_episodes} episodes done')
        if self.params['exit_when_done']:
            from rclpy.duration import Duration

            self.pubs[EPISODE_RESULT.name].wait_for_all_acked(Duration(seconds=5))
            self.done = True

    # ------------------------------------------------------------ reporting
    def summary(self) -> str:
        reco = sum(r['recognised'] for r in self.rows)
        return (
            f'{len(self.rows)}/{self.core.num_episodes} episodes, recognised {reco}, '
            f'{self.core.failures} failed, {self.core.disagreements} live/cached recognition '
            f'disagreements; {self.resends} observations published again; '
            f'{self.drops.summary()}; malformed decisions '
            f'{self.decode_decision.malformed}, perception results '
            f'{self.decode_result.malformed}'
        )


def replay_node_class() -> type:
    """``ReplayShell`` over rclpy's ``Node`` (imports rclpy)."""
    from rclpy.node import Node

    return type('ReplayNode', (ReplayShell, Node), {'__doc__': ReplayShell.__doc__})


def make_replay_node(**node_kwargs: Any) -> Any:
    """A replay_sim node (rclpy must be initialised)."""
    return replay_node_class()(**node_kwargs)


def main(args: Sequence[str] | None = None) -> int:
    from ludo_msgs_py.node_main import node_main

    return node_main(args, USAGE, make_replay_node, NODE_NAME)


if __name__ == '__main__':
    sys.exit(main())
