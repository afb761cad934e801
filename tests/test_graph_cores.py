"""The pure cores of the ROS graph, without DDS:
replay (ludo_sim.replay) and policy (ludo_policy.policy_core).

The graph's protocol is played out in-process: the replay core asks for observations, the
policy core finds their episode/step and decides, a stand-in perception answers with the
table's prediction, the replay applies decisions and ends episodes. Its per-episode rows must
equal the in-process evaluator's (``ludo_policy.evaluate.evaluate``) for the same seed: the
same property the multi-process test checks through real DDS, here fast and on a grid large
enough for out-of-bounds endings and final-view observations.
"""

from __future__ import annotations

import numpy as np
import pytest

from ludo_msgs_py.actions import to_flat
from ludo_msgs_py.classes import CLASS_KEYS
from ludo_msgs_py.records import ClassificationResult, PolicyDecision
from ludo_policy.evaluate import episode_starts, evaluate, evaluation_seeds
from ludo_policy.methods import build_policy
from ludo_policy.policy_core import DecisionMaker, EpisodeTracker, split_q
from ludo_sim import replay
from ludo_sim.aod.core import Dynamics, EnvConfig
from ludo_sim.aod.tables import synthetic_tables
from ludo_sim.aod.testing import hand_tables, view
from ludo_sim.grid import GridSpec

GRID = GridSpec.regular(5, 5, 3)


def _one_hot(stamp: int, predicted: int) -> ClassificationResult:
    scores = np.full(10, 0.0)
    scores[predicted % 10] = 1.0
    return ClassificationResult.from_scores(stamp, scores)


def play(
    tables, config, method: str, episodes: int, seed: int, live=None
) -> tuple[list[dict], replay.ReplayCore]:
    """The graph protocol in one process;
    ``live(env, view)`` is perception (default: the cache)."""
    dynamics = Dynamics(tables, config)
    envs, starts = replay.schedule(tables, config, episodes, seed, dynamics=dynamics)
    core = replay.ReplayCore(tables, config, envs, starts, dynamics)
    policy, _ = build_policy(method, tables, config)
    maker = DecisionMaker(policy, method, dynamics, 0.0, evaluation_seeds(seed)[1])
    tracker = EpisodeTracker(dynamics, envs, starts)
    live = live or (lambda e, v: int(tables.predicted[e, v]))
    rows, stamp = [], 1000
    core.final_views = 0
    while not core.done:
        stamp += 7
        request = core.next_request(stamp)
        assert request is not None
        core.offer_classification(_one_hot(stamp, live(request.env_index, request.view)))
        situation = tracker.observe(request.view)
        if request.final:
            assert situation is None, 'the policy must not decide on a final view'
            core.final_views += 1
        else:
            assert situation is not None and (situation.episode, situation.t) == (
                request.episode,
                request.t,
            )
            action, qt, qr = maker.act({}, situation)
            decision = maker.decision(stamp, situation, action, qt, qr)
            tracker.decided(situation, action)
            step = core.apply(PolicyDecision.from_json(decision.to_json()))
            if step.kind != 'result':
                continue
        assert core.ready()
        finished = core.finish(method)
        rows.append(finished.row)
        again, problems = replay.rebuild_row(
            dynamics,
            finished.result.episode,
            finished.row['env_index'],
            finished.row['start_view'],
            finished.row['actions'],
            finished.result,
        )
        assert problems == [] and again['return'] == pytest.approx(
            finished.row['return'], abs=1e-12
        )
    assert tracker.desyncs == 0
    return rows, core


@pytest.mark.parametrize('method', ['passive', 'forward', 'oracle'])
@pytest.mark.parametrize('oob', ['discard', 'mask'])
def test_graph_protocol_equals_in_process_evaluator(method: str, oob: str) -> None:
    tables = synthetic_tables(GRID, 12, seed=3)
    config = EnvConfig(oob=oob)
    rows, core = play(tables, config, method, 60, seed=5)
    expected = evaluate(
        build_policy(method, tables, config)[0], tables, config, episodes=60, seed=5, batch_size=16
    ).records.to_json(tables)
    assert len(rows) == len(expected) == 60
    for got, want in zip(rows, expected):
        for key in (
            'env',
            'start_view',
            'final_view',
            'actions',
            'recognised',
            'out_of_bounds',
            'distance',
        ):
            assert got[key] == want[key], (key, got, want)
        assert got['return'] == pytest.approx(want['return'], abs=1e-6)
        assert got['undiscounted_return'] == pytest.approx(want['undiscounted_return'], abs=1e-6)
    assert core.disagreements == 0
    if method == 'forward':  # episodes ending on the T_max-th move: the final view was observed
        assert core.final_views > 0
        if oob == 'discard':
            assert any(r['out_of_bounds'] for r in rows)


def test_schedule_is_the_evaluators_and_can_be_pinned() -> None:
    tables = synthetic_tables(GRID, 6, seed=1)
    config = EnvConfig()
    dyn = Dynamics(tables, config)
    envs, starts = replay.schedule(tables, config, 9, seed=4, dynamics=dyn)
    e2, s2 = episode_starts(dyn, 9, evaluation_seeds(4)[0])
    assert np.array_equal(envs, e2) and np.array_equal(starts, s2)
    name = tables.env_names[2]
    envs, starts = replay.schedule(tables, config, 5, seed=4, env_name=name)
    assert set(envs.tolist()) == {2} and all(tables.localisable[2, s] for s in starts)
    good = int(np.flatnonzero(tables.valid[2] & tables.localisable[2])[0])
    _, starts = replay.schedule(tables, config, 3, seed=4, env_name=name, start_view=good)
    assert starts.tolist() == [good] * 3
    with pytest.raises(replay.ReplayError, match='not one of'):
        replay.schedule(tables, config, 3, seed=0, env_name='nope/0')


def _core(**kw):
    tables = hand_tables(2, correct_views={0: [view(1, 1, 0)], 1: [view(1, 2, 0)]})
    config = EnvConfig(t_max=2)
    envs = np.array([0, 1])
    starts = np.array([view(1, 1, 0), view(1, 1, 0)])
    return tables, config, replay.ReplayCore(tables, config, envs, starts, **kw)


def _decision(stamp: int, step: int, cell, kind: str, rng: int = 1) -> PolicyDecision:
    from ludo_msgs_py.actions import displacement

    d = displacement(kind, rng)
    return PolicyDecision(
        stamp,
        'test',
        step,
        'stop' if kind == 'stop' else 'move',
        kind,
        rng,
        4,
        tuple(cell),
        tuple(c + x for c, x in zip(cell, d)),
        (),
        (),
    )


def test_unsynchronised_decisions_are_refused_and_change_nothing() -> None:
    tables, config, core = _core()
    req = core.next_request(10)
    assert (req.episode, req.view, req.t, req.final) == (0, view(1, 1, 0), 0, False)
    for bad, match in [
        (_decision(11, 0, (1, 1, 0), 'stop'), 'stamp'),
        (_decision(10, 1, (1, 1, 0), 'stop'), 'step'),
        (_decision(10, 0, (0, 1, 0), 'stop'), 'cell'),
    ]:
        with pytest.raises(replay.Unsynchronised, match=match):
            core.apply(bad)
    assert core.awaiting == 'decision' and core.episode.actions == []
    assert core.next_request(20) is None  # nothing new until the decision arrives
    step = core.apply(_decision(10, 0, (1, 1, 0), 'stop'))
    assert step.kind == 'result' and step.stamp_ns == 10
    with pytest.raises(replay.Unsynchronised):  # the episode is over: no second decision
        core.apply(_decision(10, 0, (1, 1, 0), 'stop'))
    assert not core.offer_classification(_one_hot(99, 0))  # not an observation of this episode
    assert not core.ready()
    assert core.offer_classification(_one_hot(10, 0)) and core.ready()
    done = core.finish('test')
    assert done.result.recognised and done.result.predicted_label == CLASS_KEYS[0]
    assert done.result.episode_return == pytest.approx(0.5)


def test_final_view_is_observed_and_live_recognition_decides() -> None:
    tables, config, core = _core()
    core.next_request(1)
    core.apply(_decision(1, 0, (1, 1, 0), 'stop'))
    core.offer_classification(_one_hot(1, 0))
    core.finish('test')
    req = core.next_request(2)  # episode 1 starts at (1, 1, 0); its best view is north
    assert (req.episode, req.env_index, req.t) == (1, 1, 0)
    assert core.apply(_decision(2, 0, (1, 1, 0), 'east')).kind == 'observe'
    req = core.next_request(3)
    assert (req.view, req.t, req.final) == (view(2, 1, 0), 1, False)
    step = core.apply(_decision(3, 1, (2, 1, 0), 'west'))  # the T_max-th decision, a move
    assert step.kind == 'final'
    req = core.next_request(4)
    assert req.final and req.view == view(1, 1, 0)
    # the cache says "wrong" at (1, 1, 0) for env 1; the live classifier is right: live wins
    core.offer_classification(_one_hot(4, 1))
    done = core.finish('test')
    assert done.result.recognised and core.disagreements == 1
    assert done.row['return'] == pytest.approx(-0.01 - 0.01 + 0.9 * (0.5 - 0.01))
    assert core.done and core.next_request(5) is None


def test_failure_and_out_of_bounds_are_never_recognised() -> None:
    tables, config, core = _core()
    core.next_request(1)
    core.apply(_decision(1, 0, (1, 1, 0), 'east', 4))  # off the 3x3 grid
    assert core.episode.out_of_bounds
    core.offer_classification(_one_hot(1, 0))  # right label, but out of bounds
    done = core.finish('test')
    assert (
        not done.result.recognised
        and done.result.predicted_label is None
        and done.result.out_of_bounds
    )
    core.next_request(2)
    done = core.finish('test', failure='vehicle timeout')
    assert (
        not done.result.recognised
        and core.failures == 1
        and done.row['failure'] == 'vehicle timeout'
    )


def test_rebuild_row_flags_results_that_do_not_fit_the_decisions() -> None:
    tables, config, core = _core()
    core.next_request(1)
    core.apply(_decision(1, 0, (1, 1, 0), 'stop'))
    core.offer_classification(_one_hot(1, 0))
    done = core.finish('test')
    dyn = Dynamics(tables, config)
    row, problems = replay.rebuild_row(dyn, 0, 0, view(1, 1, 0), [to_flat('stop', 1)], done.result)
    assert problems == [] and row['return'] == done.row['return']
    _, problems = replay.rebuild_row(
        dyn, 0, 0, view(1, 1, 0), [to_flat('north', 1), to_flat('stop', 1)], done.result
    )
    assert any('final_cell' in p for p in problems) and any('steps' in p for p in problems)


def test_tracker_resynchronises_on_an_aborted_episode() -> None:
    tables = hand_tables(2)
    dyn = Dynamics(tables, EnvConfig(t_max=3))
    tracker = EpisodeTracker(dyn, np.array([0, 1, 0]), np.array([view(1, 1, 0)] * 3))
    s = tracker.observe(view(1, 1, 0))
    tracker.decided(s, to_flat('north', 1, 4))
    assert (tracker.k, tracker.t) == (0, 1)
    assert tracker.on_episode_result(0)  # the replay gave up on episode 0
    s = tracker.observe(view(1, 1, 0))
    assert (s.episode, s.t, s.env_index) == (1, 0, 1)
    assert not tracker.on_episode_result(0)  # old news


def test_split_q_is_exact_for_dual_branch_values() -> None:
    rng = np.random.default_rng(0)
    q_type, q_range = rng.normal(size=7), rng.normal(size=4)
    joint = (q_type[:, None] + q_range[None, :]).reshape(-1)
    t, r = split_q(joint, 4)
    assert np.allclose(np.add.outer(t, r).reshape(-1), joint)


def test_drop_counter_counts_and_limits_reports() -> None:
    lines: list[str] = []
    drops = replay.DropCounter(lines.append, verbose=2)
    for n in range(5):
        drops('/t', 'malformed', f'bad {n}')  # one kind of problem: reported twice
    drops('/u', 'unsynchronised', 'late')
    assert drops.total == 6 and drops.counts == {'/t': 5, '/u': 1}
    assert len(lines) == 3 and 'dropped malformed message on /t (1 so far): bad 0' == lines[0]
    assert '/t: 5' in drops.summary() and 'unsynchronised: 1' in drops.summary()


def test_vehicle_arrival_snaps_to_the_grid_within_tolerance() -> None:
    grid = GridSpec.regular(3, 3, 2)
    v = grid.view_index((2, 1, 0))
    x, y, z = grid.position((2, 1, 0))
    assert replay.arrived(grid, v, (x + 1.5, y - 1.0, z), 2.0)
    assert not replay.arrived(grid, v, (x + 3.0, y, z), 2.0)  # the right cell, not there yet
    assert not replay.arrived(grid, v, (x - 40.0, y, z), 50.0)  # nearest is another cell


def test_resized_frames_scale_image_mask_and_box() -> None:
    tables = hand_tables(1)
    frame = replay.TableFrames(tables, size=100).frame(0, view(1, 1, 0))
    big = replay.resized(frame, 300)
    assert big.image.shape == (300, 300, 3) and big.mask.shape == (300, 300)
    assert big.box == tuple(3 * v for v in frame.box)
    assert set(np.unique(big.mask)) <= set(np.unique(frame.mask))
    assert replay.resized(frame, 0) is frame
