"""The replay publishes an unanswered observation again (same stamp) after ``resend_after_s``,
and a reader that already had it answers once: the lost-frame stall is gone, nothing doubles.

The replay node runs in this process on stand-in frames of synthetic tables; the test node plays
perception and policy. It ignores the first copy of the first observation (as a loaded reader
whose queue overflowed would lose it) and answers through the real ``ExactTimeSynchronizer``,
which calls back once per stamp however many copies arrive.
"""

from __future__ import annotations

import time

from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String

from ludo_msgs_py import codecs
from ludo_msgs_py.records import ClassificationResult, EpisodeResult, PolicyDecision
from ludo_msgs_py.sync import ExactTimeSynchronizer
from ludo_msgs_py.topics import (
    CAMERA_IMAGE,
    EPISODE_RESULT,
    OBSERVATION_TOPICS,
    PERCEPTION_RESULT,
    POLICY_DECISION,
)
from ludo_sim.aod.tables import synthetic_tables
from ludo_sim.grid import GridSpec


def test_an_unanswered_observation_is_published_again_and_answered_once(tmp_path) -> None:
    import rclpy
    from rclpy.parameter import Parameter

    from ludo_sim.replay_node import make_replay_node

    tables = synthetic_tables(GridSpec.regular(3, 3, 2), 2, seed=0)
    tables.save(tmp_path / 'tables')
    context = Context()
    rclpy.init(context=context)
    try:
        params = {
            'tables': str(tmp_path / 'tables'),
            'episodes': 2,
            't_max': 1,  # one decision per episode
            'min_observation_subscribers': 1,
            'resend_after_s': 0.3,
        }
        replay = make_replay_node(
            context=context,
            parameter_overrides=[Parameter(k, value=v) for k, v in params.items()],
        )
        peer = rclpy.create_node('resend_peer', context=context)
        copies: dict[int, int] = {}
        answered: list[int] = []
        results: list[EpisodeResult] = []
        decision_pub = peer.create_publisher(
            String, POLICY_DECISION.name, POLICY_DECISION.qos_profile()
        )
        result_pub = peer.create_publisher(
            String, PERCEPTION_RESULT.name, PERCEPTION_RESULT.qos_profile()
        )

        def answer(stamp: int, msgs: dict) -> None:
            answered.append(stamp)
            scores = [0.0] * 10
            result_pub.publish(
                codecs.record_to_msg(ClassificationResult.from_scores(stamp, scores))
            )
            pose = codecs.decode_observation(msgs).pose
            cell = tables.grid.nearest_cell(*pose.position)
            decision = PolicyDecision(
                stamp_ns=stamp,
                policy='test',
                step=0,
                decision='stop',
                action_type='stop',
                action_range=1,
                max_range=4,
                current_cell=cell,
                target_cell=cell,
                q_type=(),
                q_range=(),
            )
            decision_pub.publish(codecs.record_to_msg(decision))

        sync = ExactTimeSynchronizer([r.name for r in OBSERVATION_TOPICS], answer)

        def feed(name: str):
            def on(msg) -> None:
                stamp = codecs.stamp_of(msg)
                if name == CAMERA_IMAGE.name:
                    copies[stamp] = copies.get(stamp, 0) + 1
                    if len(copies) == 1 and copies[stamp] == 1:
                        return  # the first copy of the first observation is "lost"
                sync.add(name, stamp, msg)

            return on

        for row in OBSERVATION_TOPICS:
            peer.create_subscription(
                row.message_class(), row.name, feed(row.name), row.qos_profile()
            )
        peer.create_subscription(
            String,
            EPISODE_RESULT.name,
            lambda m: results.append(EpisodeResult.from_json(m.data)),
            EPISODE_RESULT.qos_profile(),
        )
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(replay)
        executor.add_node(peer)
        deadline = time.monotonic() + 30
        while len(results) < 2 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        # let any further copy arrive: none may be answered twice
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        assert [r.episode for r in results] == [0, 1]
        first = min(copies)
        assert copies[first] >= 2  # published again after it went unanswered
        assert replay.resends >= 1 and 'observations published again' in replay.summary()
        assert sorted(answered) == sorted(set(answered)) == sorted(copies)  # once per stamp
        assert sync.stats.late + sync.stats.duplicates >= 1  # the copies it already had
    finally:
        rclpy.try_shutdown(context=context)
