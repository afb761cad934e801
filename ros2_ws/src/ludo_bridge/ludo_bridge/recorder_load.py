"""A deterministic synthetic run on every topic of the table, and a process that publishes it.

The recorder's tests and bench need a real publisher on the other side of DDS, and their
readers need to know what was sent. ``synthetic_run(seed, ...)`` is a pure function of its
arguments: it returns the messages of N short episodes in publication order (camera_info and the
class list first, then per decision an observation - image, box, pose, fix -, its perception
result, the full frame with its detections and target track, the decision, the goal and a
vehicle state, and per episode its ``EpisodeResult``) and the episode results themselves.
The episodes obey the environment's rules (ludo_msgs_py.actions for moves, ludo_sim.aod.reward
for eq. 3), so a recorded synthetic run is a valid input for ``ludo bag eval`` too.

``python -m ludo_bridge.recorder_load --episodes 3 --seed 0`` publishes it: it waits until every
topic has a subscriber, publishes at ``--rate`` observations per second (``--rate 0``: as fast as
the reliable writers accept), prints one JSON line with the per-topic counts it published, then
lingers so reliable delivery completes. After the subscribers matched it waits ``--settle`` s
(default 1): a writer sees a reader before that reader has matched the writer, and volatile
samples sent in between are lost. ``--repeat N`` sends the run N times (bench load).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ludo_msgs_py import topics as T
from ludo_msgs_py.actions import DEFAULT_MAX_RANGE, displacement, move_distance
from ludo_msgs_py.classes import CLASS_KEYS
from ludo_msgs_py.records import (
    ClassificationResult,
    ClassList,
    DetectionList,
    EpisodeResult,
    PolicyDecision,
    TargetTrack,
    VehicleState,
)

GRID_STEP_M = (40.0, 40.0, 30.0)
GRID_SHAPE = (11, 11, 6)
ORIGIN_LAT, ORIGIN_LON = 30.25, 120.1


@dataclass
class SyntheticRun:
    """What a synthetic run publishes, in order, and the truth a reader compares against."""

    messages: list[tuple[str, Any]]  # (topic name, message object) in publication order
    episodes: list[EpisodeResult]
    decisions: list[PolicyDecision]
    config: dict[str, Any] = field(default_factory=dict)
    # eq. 3 reward of each decision, per episode
    rewards: list[list[float]] = field(default_factory=list)

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for name, _ in self.messages:
            out[name] = out.get(name, 0) + 1
        return out


def _pose_of(cell: tuple[int, int, int]) -> Any:
    from ludo_msgs_py.codecs import CameraPose

    x, y, z = ((c - s // 2) * step for c, s, step in zip(cell, GRID_SHAPE, GRID_STEP_M))
    azimuth = (np.degrees(np.arctan2(-x, -y)) + 360.0) % 360.0 if (x or y) else 0.0
    return CameraPose(float(x), float(y), float(z + 120.0), float(azimuth), -60.0)


def synthetic_run(
    seed: int = 0,
    episodes: int = 3,
    image_px: int = 64,
    t_max: int = 4,
    max_range: int = DEFAULT_MAX_RANGE,
    policy: str = 'synthetic',
    oob_every: int = 3,
    start_ns: int = 1_000_000_000,
    period_ns: int = 100_000_000,
) -> SyntheticRun:
    """N episodes of random moves/stops (see the module docstring); every ``oob_every``-th
    episode ends with a move out of the grid (0 = never)."""
    from ludo_msgs_py import codecs as C
    from ludo_sim.aod import reward as R

    if max_range < 4:
        raise ValueError(
            f'synthetic_run: max_range {max_range} < 4 (its out-of-bounds moves need 4)'
        )
    cfg = R.PAPER_REWARD
    synth = _Synth(np.random.default_rng(seed), image_px, start_ns, period_ns)
    intr = C.Intrinsics(image_px, image_px, 300.0, 300.0, image_px / 2, image_px / 2)
    synth.msgs.append(
        (T.CAMERA_INFO.name, C.intrinsics_to_camera_info(intr, start_ns, T.CAMERA_INFO.frame_id))
    )
    synth.msgs.append((T.PERCEPTION_CLASSES.name, C.record_to_msg(ClassList.local())))
    results: list[EpisodeResult] = []
    all_rewards: list[list[float]] = []
    for episode in range(int(episodes)):
        oob_episode = oob_every > 0 and episode % oob_every == oob_every - 1
        result, rewards = synth.episode(episode, t_max, max_range, policy, oob_episode, cfg)
        results.append(result)
        all_rewards.append(rewards)
        synth.msgs.append((T.EPISODE_RESULT.name, C.record_to_msg(result)))
    config = {
        't_max': t_max,
        'max_range': max_range,
        'oob': 'discard',
        'reward': {'d1': cfg.d1, 'd2': cfg.d2, 'c': cfg.c, 'gamma': cfg.gamma},
        'episodes': int(episodes),
        'seed': int(seed),
        'policy': policy,
        'part': 'test',
        'split': 1,
    }
    return SyntheticRun(synth.msgs, results, synth.decisions, config, all_rewards)


class _Synth:
    """``synthetic_run``'s state: the random draws (in a fixed order: the same seed is the same
    run), the stamp, the messages and decisions so far."""

    def __init__(self, rng: np.random.Generator, image_px: int, start_ns: int, period_ns: int):
        self.rng, self.image_px, self.stamp, self.period_ns = rng, image_px, start_ns, period_ns
        self.msgs: list[tuple[str, Any]] = []
        self.decisions: list[PolicyDecision] = []

    def episode(
        self, episode: int, t_max: int, max_range: int, policy: str, oob_episode: bool, cfg: Any
    ) -> tuple[EpisodeResult, list[float]]:
        """One episode's messages; its result (not yet published) and rewards."""
        from ludo_sim.aod import reward as R

        rng = self.rng
        label = CLASS_KEYS[int(rng.integers(len(CLASS_KEYS)))]
        cell = tuple(int(v) for v in (rng.integers(2, 8), rng.integers(2, 8), rng.integers(1, 4)))
        start_cell = cell
        n_moves = int(rng.integers(0, t_max + 1))
        rewards: list[float] = []
        distance = 0
        predicted: str | None = None
        oob = False
        for t in range(t_max):
            seen = self.observe(cell, bool(rng.random() < 0.6), label)
            is_last = t == t_max - 1
            stop = t >= n_moves and not (oob_episode and not is_last)
            oob_move = oob_episode and (is_last or t >= n_moves)
            kind, rng_, target = self.move(cell, oob_move, stop)
            self.decide(
                PolicyDecision(
                    self.stamp,
                    policy,
                    t,
                    'stop' if kind == 'stop' else 'move',
                    kind,
                    rng_,
                    max_range,
                    cell,
                    target,
                    (),
                    (),
                ),
                target if kind != 'stop' and not oob_move else cell,
                t,
                t_max,
            )
            d = move_distance(kind, rng_)
            distance += d
            terminal = stop or oob_move or is_last
            if oob_move:
                oob, predicted = True, None
                recognised = False
            elif stop:
                predicted = seen
                recognised = predicted == label
            else:
                cell = target
                recognised = False
                if terminal:  # T_max-th decision: classify the view it lands on
                    predicted = self.observe(cell, bool(rng.random() < 0.6), label)
                    recognised = predicted == label
            rewards.append(
                float(R.reward(int(terminal), int(recognised), int(kind == 'stop'), d, cfg))
            )
            if terminal:
                break
        result = EpisodeResult(
            self.stamp,
            f'1-{1 + episode % 4}-1',
            0,
            episode,
            policy,
            len(rewards),
            distance,
            float(sum(rewards)),
            bool(predicted == label),
            label,
            predicted,
            start_cell,
            cell,
            oob,
        )
        return result, rewards

    def move(
        self, cell: tuple[int, int, int], oob_move: bool, stop: bool
    ) -> tuple[str, int, tuple[int, ...]]:
        """(kind, range, target cell) of a step's decision."""
        if oob_move:  # straight down through the ground: k + 1 <= 4 <= max_range
            kind, rng_ = 'down', cell[2] + 1
            return kind, rng_, tuple(c + d for c, d in zip(cell, displacement(kind, rng_)))
        if stop:
            return 'stop', 1, cell
        kind, rng_ = ('north', 'east')[int(self.rng.integers(2))], int(self.rng.integers(1, 3))
        return kind, rng_, tuple(c + d for c, d in zip(cell, displacement(kind, rng_)))

    def observe(self, at: tuple[int, int, int], correct: bool, label: str) -> str:
        """One observation's messages (image, box, pose, mask, fix, perception, full frame,
        detections) at the next stamp; returns the perception's label."""
        from ludo_msgs_py import codecs as C

        rng, image_px, msgs = self.rng, self.image_px, self.msgs
        self.stamp += self.period_ns
        stamp = self.stamp
        image = rng.integers(0, 256, size=(image_px, image_px, 3), dtype=np.uint8)
        obs = C.Observation(stamp, image, (4.0, 6.0, image_px - 5.0, image_px - 3.0), _pose_of(at))
        for name, msg in C.encode_observation(obs).items():
            msgs.append((name, msg))
        mask = rng.integers(0, 5, size=(image_px, image_px), dtype=np.uint8)
        msgs.append(
            (T.CAMERA_MASK.name, C.image_to_msg(mask, 'mono8', stamp, T.CAMERA_MASK.frame_id))
        )
        fix = C.GeoFix(ORIGIN_LAT + at[1] * 1e-4, ORIGIN_LON + at[0] * 1e-4, at[2] * 30.0)
        msgs.append((T.UAV_FIX.name, C.fix_to_msg(fix, stamp, T.UAV_FIX.frame_id)))
        scores = rng.random(len(CLASS_KEYS)) * 0.1
        scores[
            CLASS_KEYS.index(label) if correct else (CLASS_KEYS.index(label) + 1) % len(CLASS_KEYS)
        ] = 1.0
        result = ClassificationResult.from_scores(stamp, scores / scores.sum())
        msgs.append((T.PERCEPTION_RESULT.name, C.record_to_msg(result)))
        # the full frame and what the detection node makes of it (no rng draw: the rest of
        # the run stays what it was before these topics)
        frame = np.full((image_px, image_px, 3), 90, np.uint8)
        msgs.append(
            (
                T.CAMERA_PANORAMA.name,
                C.image_to_msg(frame, 'rgb8', stamp, T.CAMERA_PANORAMA.frame_id),
            )
        )
        f = image_px * 2.0  # the patch camera: the patch is the full frame's centre, zoomed x2
        c = (image_px - 1) / 2
        intr = C.Intrinsics(image_px, image_px, f, f, c, c)
        msgs.append(
            (
                T.CAMERA_SLICE_INFO.name,
                C.intrinsics_to_camera_info(intr, stamp, T.CAMERA_SLICE_INFO.frame_id),
            )
        )
        box = (4.0, 6.0, 9.0, 10.0)
        found = DetectionList(stamp, image_px, image_px, (box,), (0.9,))
        msgs.append((T.DETECTION_BOXES.name, C.record_to_msg(found)))
        track = TargetTrack(stamp, 'tracked', box, box, 0.9, 1.0, 0)
        msgs.append((T.DETECTION_TARGET.name, C.record_to_msg(track)))
        return result.label

    def decide(self, decision: PolicyDecision, goal: tuple[int, ...], t: int, t_max: int) -> None:
        """A decision's messages: the decision, the goal pose, the vehicle's state."""
        from ludo_msgs_py import codecs as C

        self.decisions.append(decision)
        stamp = self.stamp
        self.msgs.append((T.POLICY_DECISION.name, C.record_to_msg(decision)))
        self.msgs.append(
            (T.POLICY_GOAL.name, C.pose_to_msg(_pose_of(goal), stamp, T.POLICY_GOAL.frame_id))
        )
        pose = _pose_of(goal)
        state = VehicleState(
            stamp,
            pose.position,
            ORIGIN_LAT,
            ORIGIN_LON,
            pose.z,
            pose.azimuth_deg,
            pose.pitch_deg,
            'mission',
            True,
            t_max,
            t,
            t,
        )
        self.msgs.append((T.VEHICLE_STATE.name, C.record_to_msg(state)))


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='python -m ludo_bridge.recorder_load',
        description='Publish a deterministic synthetic LUDO run over DDS.',
    )
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--episodes', type=int, default=3)
    parser.add_argument('--image-px', type=int, default=64)
    parser.add_argument(
        '--rate', type=float, default=0.0, help='observations/s (0 = as fast as possible)'
    )
    parser.add_argument('--repeat', type=int, default=1, help='send the run this many times')
    parser.add_argument(
        '--only', default='', help='comma-separated topics to publish (default all)'
    )
    parser.add_argument(
        '--linger', type=float, default=2.0, help='seconds to stay up after the last message'
    )
    parser.add_argument(
        '--timeout', type=float, default=30.0, help='give up waiting for subscribers'
    )
    parser.add_argument(
        '--settle',
        type=float,
        default=1.0,
        help='seconds to wait after every topic has a subscriber: the writer sees the reader '
        'before the reader has matched the writer, and a volatile sample sent in between '
        'is lost',
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)

    from ludo_msgs_py.rosenv import ensure_ros_env

    ensure_ros_env()
    import rclpy

    run = synthetic_run(args.seed, args.episodes, args.image_px)
    only = {t for t in args.only.split(',') if t}
    rclpy.init()
    node = rclpy.create_node('ludo_recorder_load')
    try:
        pubs = {
            row.name: node.create_publisher(row.message_class(), row.name, row.qos_profile())
            for row in T.TOPICS
            if not only or row.name in only
        }
        deadline = time.monotonic() + args.timeout
        while any(p.get_subscription_count() == 0 for p in pubs.values()):
            if time.monotonic() > deadline:
                print('recorder_load: no subscriber matched in time', file=sys.stderr)
                return 1
            rclpy.spin_once(node, timeout_sec=0.05)
        settle = time.monotonic() + args.settle
        while time.monotonic() < settle:
            rclpy.spin_once(node, timeout_sec=0.05)
        print('recorder_load: matched, publishing', file=sys.stderr, flush=True)
        started = time.monotonic()
        sent = _publish(run, pubs, args.rate, args.repeat)
        elapsed = time.monotonic() - started
        print(json.dumps({'sent': sent, 'seconds': round(elapsed, 3)}), flush=True)
        linger = time.monotonic() + args.linger
        while time.monotonic() < linger:
            rclpy.spin_once(node, timeout_sec=0.05)
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _publish(run: SyntheticRun, pubs: dict[str, Any], rate: float, repeat: int) -> dict[str, int]:
    """Publish the run's messages ``repeat`` times (images paced at ``rate``/s, 0 = at once);
    returns the count per topic."""
    sent: dict[str, int] = {}
    period = 1.0 / rate if rate > 0 else 0.0
    next_obs = time.monotonic()
    for _ in range(max(1, repeat)):
        for name, msg in run.messages:
            if name not in pubs:
                continue
            if name == T.CAMERA_IMAGE.name and period:
                next_obs += period
                delay = next_obs - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            pubs[name].publish(msg)
            sent[name] = sent.get(name, 0) + 1
    return sent


if __name__ == '__main__':
    sys.exit(main())
