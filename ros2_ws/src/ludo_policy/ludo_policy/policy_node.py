"""policy: the active-observation policy as a ROS 2 node (decisions and goals from observations).

A thin shell around ``ludo_policy.policy_core``: it regroups each observation (image, box, pose
by exact stamp; + mask for a mask-purified learned policy), finds its episode/step with the
``EpisodeTracker``, asks the policy (``DecisionMaker``) and publishes the ``PolicyDecision``
(with Q-values when the policy has them) and the goal pose (the decided cell in ``ludo_map``
aimed at the subregion centre; a stop or an out-of-grid move holds the current pose).

Heuristics are served by ``--method`` name through ``ludo_policy.methods.build_policy``.
Learned policies (``policy:=RUN/``) need ``ludo_policy.learners`` (see ``load_learned``).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import Any

from ludo_msgs_py import codecs
from ludo_msgs_py.codecs import CameraPose, RecordDecoder
from ludo_msgs_py.sync import ExactTimeSynchronizer, attach
from ludo_msgs_py.topics import (
    CAMERA_IMAGE,
    CAMERA_MASK,
    EPISODE_RESULT,
    OBSERVATION_TOPICS,
    POLICY_DECISION,
    POLICY_GOAL,
)
from ludo_policy.policy_core import (
    POLICY_PARAMS,
    DecisionMaker,
    EpisodeTracker,
    PolicyNodeError,
)
from ludo_sim import replay
from ludo_sim.grid import look_at_centre

USAGE = f"""usage: policy [-h] [--ros-args -p NAME:=VALUE ... | --params-file FILE]

Serve an active-observation policy on the LUDO graph: one PolicyDecision (+ goal pose) per
observation of /ludo/camera/image + /ludo/target/box + /ludo/uav/pose (exact stamp).

{POLICY_PARAMS.usage()}
example:
  policy --ros-args -p method:=forward -p artifacts:=ART -p part:=test -p episodes:=20
"""

NODE_NAME = 'policy'


def load_learned(run_dir: str, classifier_path: str) -> tuple[Any, Any]:
    """(LearnedPolicy, FeatureExtractor) of a run directory; PolicyNodeError when it cannot serve.

    The features are computed from the live image with the backbone and purifier recorded in
    the training cache's fingerprint; a classifier whose trunk differs is a start-up error.
    """
    from ludo_policy.learners.agent import LearnedPolicy
    from ludo_policy.sb3_baseline import is_sb3_run

    if is_sb3_run(run_dir):
        raise PolicyNodeError(
            f'policy {run_dir}: a Stable-Baselines3 run; the policy node serves LUDO learners '
            f'(policy.pt) only, evaluate SB3 runs with `ludo policy eval --policy RUN/`'
        )
    policy = LearnedPolicy.load(run_dir)
    from ludo_perception.perception_core import FeatureExtractor

    extractor = FeatureExtractor.for_fingerprint(
        policy.cache_fingerprint,
        classifier_path,
        policy.observation.feature_source,
        confidence=policy.observation.confidence,
        predicted=policy.observation.predicted,
    )
    return policy, extractor


class PolicyShell:
    """ROS shell of the policy core (see the module docstring); ``PolicyNode`` is this over
    rclpy's ``Node`` (``policy_node_class``), so importing the module needs no rclpy."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        p = self._declare_parameters()
        self.params = p
        plan = replay.episode_plan(p)
        tables, config, envs, starts = plan.tables, plan.config, plan.envs, plan.starts
        self.dynamics = plan.dynamics
        self.grid = tables.grid
        self.tracker = EpisodeTracker(self.dynamics, envs, starts)
        policy, name = self._load_policy(p, tables, config)
        from ludo_sim.aod.schedule import evaluation_seeds

        self.maker = DecisionMaker(
            policy, name, self.dynamics, p['epsilon'], evaluation_seeds(p['seed'])[1]
        )
        if self.extractor is not None:
            warm = time.monotonic()
            self._warm_up(int(envs[0]), int(starts[0]))
            self.get_logger().info(
                f'warmed the features and the policy up in {time.monotonic() - warm:.2f} s'
            )
        self.drops = replay.DropCounter(self.get_logger().warning)
        self.done = False
        self.decisions = 0
        self.pending: list[tuple[int, dict[str, Any]]] = []  # observations held until wired
        self._create_endpoints()
        self.get_logger().info(
            f'policy {name} ({"learned " + p["policy"] if p["policy"] else "method"}), '
            f'epsilon {p["epsilon"]}, {envs.size} scheduled episodes'
        )

    def _load_policy(self, p: dict[str, Any], tables: Any, config: Any) -> tuple[Any, str]:
        """(policy, name): a learned run's (with its feature extractor) or a method's."""
        self.extractor = None
        if p['policy']:
            import torch

            torch.set_num_threads(max(1, int(p['threads'])))
            from ludo_sim.artifacts import classifier_path

            policy, self.extractor = load_learned(
                p['policy'],
                p['classifier'] or str(classifier_path(p['artifacts'], p['split'])),
            )
            check = getattr(policy, 'check_tables', None)
            if check is not None:
                check(tables)  # the tables' features must be the ones it was trained on
            return policy, getattr(policy, 'name', None) or 'learned'
        from ludo_policy.methods import HEURISTIC_NAMES, build_policy, train_tables_for

        if p['method'] not in HEURISTIC_NAMES:
            raise PolicyNodeError(
                f'parameter method: {p["method"]!r} is not one of '
                f'{", ".join(HEURISTIC_NAMES)} (or give policy:=RUN/)'
            )
        policy, _ = build_policy(
            p['method'],
            tables,
            config,
            **train_tables_for(p['method'], p['artifacts'], p['split'], p['part'], p['tables']),
            seed=p['seed'],
        )
        return policy, p['method']

    def _create_endpoints(self) -> None:
        from std_msgs.msg import String

        self.decision_pub = self.create_publisher(
            String, POLICY_DECISION.name, POLICY_DECISION.qos_profile()
        )
        self.goal_pub = self.create_publisher(
            POLICY_GOAL.message_class(), POLICY_GOAL.name, POLICY_GOAL.qos_profile()
        )
        rows = list(OBSERVATION_TOPICS)
        if self.extractor is not None and self.extractor.needs_mask:
            rows.append(CAMERA_MASK)
        self.sync = ExactTimeSynchronizer(
            [r.name for r in rows], self.on_observation, max_pending=16
        )
        attach(self, self.sync, rows)
        self.decode_episode = RecordDecoder(EPISODE_RESULT)
        self.create_subscription(
            String, EPISODE_RESULT.name, self.on_episode_result, EPISODE_RESULT.qos_profile()
        )
        self.create_timer(0.05, self.flush_pending)
        self.add_on_set_parameters_callback(self.on_set_parameters)

    def _warm_up(self, env_index: int, view: int) -> None:
        """A learned policy's first observation, on a blank frame, before any publisher or
        subscription exists: the graph is reported ready only once the backbone, the
        classifier (confidence input) and the policy network have each run once."""
        import numpy as np

        from ludo_policy.policy_core import Situation

        size = 64
        image = np.zeros((size, size, 3), np.uint8)
        mask = np.zeros((size, size), np.uint8) if self.extractor.needs_mask else None
        box = (size / 4, size / 4, 3 * size / 4, 3 * size / 4)
        obs = self.extractor.observation(image, box, mask, 0.0, 0, -1, self.dynamics.num_actions)
        self.maker.warm_up(obs, Situation(0, env_index, view, 0, -1))

    def _declare_parameters(self) -> dict[str, Any]:
        from ludo_msgs_py.node_main import declare

        return declare(self, POLICY_PARAMS)

    def on_set_parameters(self, params: list[Any]) -> Any:
        from rcl_interfaces.msg import SetParametersResult

        from ludo_msgs_py.node_main import refuse_invalid

        refused = refuse_invalid(params, POLICY_PARAMS)
        if refused is not None:
            return refused
        for q in params:
            if q.name == 'epsilon':
                self.maker.epsilon = float(q.value)
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------ inputs
    def on_observation(self, stamp_ns: int, msgs: dict[str, Any]) -> None:
        if self.decision_pub.get_subscription_count() == 0:
            self.pending.append((stamp_ns, msgs))  # nobody listens yet: decide once wired
            del self.pending[:-16]
            return
        self.decide(stamp_ns, msgs)

    def flush_pending(self) -> None:
        while self.pending and self.decision_pub.get_subscription_count() > 0:
            self.decide(*self.pending.pop(0))

    def decide(self, stamp_ns: int, msgs: dict[str, Any]) -> None:
        try:
            obs = codecs.decode_observation({r.name: msgs[r.name] for r in OBSERVATION_TOPICS})
            h, w = obs.image.shape[:2]
            x0, y0, x1, y1 = obs.box
            if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
                raise ValueError(f'box {list(obs.box)} is not inside the {w}x{h} image')
            cell = self.grid.cell_at(*obs.pose.position, tol=1.0)
        except ValueError as exc:
            self.drops(CAMERA_IMAGE.name, 'invalid observation', str(exc))
            return
        view = self.grid.view_index(cell)
        situation = self.tracker.observe(view)
        if situation is None:
            return  # a final view: perception's, not ours
        try:
            features = {}
            if self.extractor is not None:
                mask = None
                if self.extractor.needs_mask:
                    mask = codecs.msg_to_image(msgs[CAMERA_MASK.name], 'mono8')
                features = self.extractor.observation(
                    obs.image,
                    obs.box,
                    mask,
                    obs.pose.azimuth_deg,
                    situation.t,
                    situation.prev_action,
                    self.dynamics.num_actions,
                )
            action, q_type, q_range = self.maker.act(features, situation)
        except ValueError as exc:
            self.drops(CAMERA_IMAGE.name, 'invalid observation', str(exc))
            return
        decision = self.maker.decision(stamp_ns, situation, action, q_type, q_range)
        self.tracker.decided(situation, action)
        self.decision_pub.publish(codecs.record_to_msg(decision))
        goal_cell = (
            decision.target_cell
            if (not decision.is_stop and self.grid.contains(decision.target_cell))
            else decision.current_cell
        )
        gx, gy, gz = self.grid.position(tuple(goal_cell))
        azimuth, pitch = look_at_centre(gx, gy, gz)
        self.goal_pub.publish(
            codecs.pose_to_msg(
                CameraPose(gx, gy, gz, azimuth, pitch), stamp_ns, POLICY_GOAL.frame_id
            )
        )
        self.decisions += 1

    def on_episode_result(self, msg: Any) -> None:
        record = self.decode_episode(msg)
        if record is None:
            self.drops(EPISODE_RESULT.name, 'malformed', self.decode_episode.last_error or '')
            return
        if self.tracker.on_episode_result(record.episode):
            self.get_logger().warning(
                f'episode {record.episode} ended on the replay side before its '
                f'decisions did (aborted?): resynchronised to episode {self.tracker.k}'
            )

    def summary(self) -> str:
        return (
            f'{self.decisions} decisions, {self.tracker.desyncs} resynchronisations; '
            f'{self.drops.summary()}; sync {self.sync.stats}'
        )


def policy_node_class() -> type:
    """``PolicyShell`` over rclpy's ``Node`` (imports rclpy)."""
    from rclpy.node import Node

    return type('PolicyNode', (PolicyShell, Node), {'__doc__': PolicyShell.__doc__})


def make_policy_node(**node_kwargs: Any) -> Any:
    return policy_node_class()(**node_kwargs)


def main(args: Sequence[str] | None = None) -> int:
    from ludo_msgs_py.node_main import node_main

    return node_main(args, USAGE, make_policy_node, NODE_NAME)


if __name__ == '__main__':
    sys.exit(main())
