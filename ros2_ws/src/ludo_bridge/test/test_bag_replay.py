"""`ludo bag eval` on a bag shaped like a `ludo run` recording, and its in-process replay.

The "recording" is made from the in-process evaluator's own per-episode records (the episodes
``ludo run --seed S`` flies: ``episode_starts`` of the seed), turned into the records the graph
publishes (a PolicyDecision per decision, an EpisodeResult per episode) and written by the
recorder core. bag eval must give ``ludo policy eval``'s numbers for that run, and its replay
through another method must give that method's ``ludo policy eval`` numbers on the same start
views.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from ludo_bridge.recorder import McapRecorder, run_metadata
from ludo_bringup.cli import main as ludo
from ludo_msgs_py.actions import displacement, from_flat
from ludo_msgs_py.classes import CLASS_KEYS
from ludo_msgs_py.codecs import record_to_msg
from ludo_msgs_py.records import EpisodeResult, PolicyDecision
from ludo_msgs_py.topics import EPISODE_RESULT, POLICY_DECISION

SEED, EPISODES, SPLIT, PART = 5, 40, 1, 'test'


@pytest.fixture(scope='module')
def world(tmp_path_factory):
    from ludo_perception.cache import cache_dir
    from ludo_sim.aod.core import EnvConfig
    from ludo_sim.aod.tables import synthetic_tables
    from ludo_sim.grid import GridSpec

    tables = synthetic_tables(GridSpec.regular(6, 6, 3), 6, seed=3, feature_dim=None)
    tables = dataclasses.replace(
        tables, env_names=[f'2-{1 + i // 3}-1/{i % 3}' for i in range(tables.num_envs)]
    )
    art = tmp_path_factory.mktemp('art')
    tables.save(cache_dir(art, SPLIT, PART))
    return tables, art, EnvConfig()


def policy_eval(method: str, tables, config):
    from ludo_policy.evaluate import evaluate
    from ludo_policy.methods import build_policy

    policy, _ = build_policy(method, tables, config)
    return evaluate(policy, tables, config, episodes=EPISODES, seed=SEED, cyclic=True)


def recording(path: Path, method: str, tables, config, result) -> None:
    """The records the graph publishes for the evaluator's episodes, written by the core."""
    rec_ = result.records
    grid = tables.grid
    rec = McapRecorder(
        path,
        metadata=run_metadata(
            config={
                **config.to_dict(),
                'seed': SEED,
                'split': SPLIT,
                'part': PART,
                'episodes': EPISODES,
                'method': method,
            }
        ),
    )
    for row in (POLICY_DECISION, EPISODE_RESULT):
        rec.add_topic(row.name, row.msg_type)
    clock = 1_000_000_000
    for k in range(EPISODES):
        cell = grid.cell_of_index(int(rec_.start_view[k]))
        start = cell
        actions = [int(a) for a in rec_.actions[k] if a >= 0]
        for t, a in enumerate(actions):
            kind, rng = from_flat(a, config.max_range)
            name = kind.name.lower()
            target = tuple(c + d for c, d in zip(cell, displacement(name, rng)))
            clock += 1_000_000
            decision = PolicyDecision(
                clock,
                method,
                t,
                'stop' if name == 'stop' else 'move',
                name,
                rng,
                config.max_range,
                cell,
                target,
                (),
                (),
            )
            rec.write(POLICY_DECISION.name, _cdr(decision), clock)
            if not (t == len(actions) - 1 and rec_.out_of_bounds[k]):
                cell = target
        env_id, target_id = tables.env_names[int(rec_.env_index[k])].split('/')
        label = CLASS_KEYS[int(tables.class_index[rec_.env_index[k]])]
        recognised = bool(rec_.recognised[k])
        predicted = (
            None
            if rec_.out_of_bounds[k]
            else label
            if recognised
            else CLASS_KEYS[(CLASS_KEYS.index(label) + 1) % len(CLASS_KEYS)]
        )
        clock += 1_000_000
        result_record = EpisodeResult(
            clock,
            env_id,
            int(target_id),
            k,
            method,
            len(actions),
            int(rec_.distance[k]),
            float(rec_.undiscounted[k]),
            recognised,
            label,
            predicted,
            start,
            grid.cell_of_index(int(rec_.final_view[k])),
            bool(rec_.out_of_bounds[k]),
        )
        rec.write(EPISODE_RESULT.name, _cdr(result_record), clock)
    rec.close()


def _cdr(record) -> bytes:
    from rclpy.serialization import serialize_message

    return serialize_message(record_to_msg(record))


def same(a: dict, b: dict) -> None:
    """Equal summaries; returns to 1e-7: the vector
    env sums float32 rewards, bag eval float64 ones."""
    for key, value in b.items():
        # by_start_occlusion: {level: {episodes, strict_recognition_rate, strict_return}}
        if isinstance(value, dict):
            assert set(a[key]) == set(value), key
            for level in value:
                same(a[key][level], value[level])
        elif isinstance(value, float):
            assert a[key] == pytest.approx(value, abs=1e-7 if 'return' in key else 1e-12), key
        else:
            assert a[key] == value, key


def test_eval_bag_gives_policy_eval_numbers_and_replays_another_method(
    world, tmp_path, capsys
) -> None:
    tables, art, config = world
    recorded = policy_eval('forward', tables, config)
    bag = tmp_path / 'forward.mcap'
    recording(bag, 'forward', tables, config, recorded)
    out = tmp_path / 'e.json'
    assert (
        ludo(
            [
                'eval-bag',  # the old spelling of `ludo bag eval` still runs
                str(bag),
                '--json',
                str(out),
                '--method',
                'passive',
                '--artifacts',
                str(art),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data['bag']['checks']['agree'], data['bag']['checks']['problems']
    # the recording's metrics = `ludo policy eval --method forward`
    same(data[PART], recorded.summary())
    same(data['replay'][PART], policy_eval('passive', tables, config).summary())
    lines = text.splitlines()
    assert lines[1].startswith('forward ') and lines[2].startswith('passive ')
    assert (
        recorded.out_of_bounds > 0
        and recorded.summary()['return'] != data['replay'][PART]['return']
    )


def test_replay_refuses_episodes_that_are_not_the_seeds(world, tmp_path, capsys) -> None:
    tables, art, config = world
    recorded = policy_eval('random', tables, config)
    bag = tmp_path / 'random.mcap'
    recording(bag, 'random', tables, config, recorded)
    other = tmp_path / 'art2'
    from ludo_perception.cache import cache_dir

    shuffled = dataclasses.replace(tables, env_names=list(reversed(tables.env_names)))
    shuffled.save(cache_dir(other, SPLIT, PART))
    assert ludo(['bag', 'eval', str(bag), '--method', 'passive', '--artifacts', str(other)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and 'not the same episodes' in err and str(bag) in err
    assert ludo(['bag', 'eval', str(bag), '--method', 'passive']) == 2
    assert 'needs --artifacts' in capsys.readouterr().err


def test_a_method_tuned_on_train_environments_is_replayed_as_policy_eval_tunes_it(
    world, tmp_path
) -> None:
    """confident-stop (and fitted-q) tune on the train part whatever part they act on; a replay
    through one on the test part must tune there too, as `ludo policy eval` and the policy node
    do, or it compares the recording with another policy."""
    from ludo_perception.cache import cache_dir
    from ludo_policy.evaluate import evaluate
    from ludo_policy.methods import build_policy
    from ludo_sim.aod.tables import synthetic_tables

    tables, art, config = world
    train = synthetic_tables(tables.grid, 6, seed=9, feature_dim=None)  # tau 0.65, test 0.7
    train.save(cache_dir(art, SPLIT, 'train'))
    try:
        tuned, extra = build_policy('confident-stop', tables, config, train_tables=train)
        _, on_test = build_policy('confident-stop', tables, config)
        assert extra['tau'] != on_test['tau']  # else this test could not tell them apart
        recorded = policy_eval('forward', tables, config)
        bag = tmp_path / 'forward.mcap'
        recording(bag, 'forward', tables, config, recorded)
        out = tmp_path / 'e.json'
        argv = ['bag', 'eval', str(bag), '--json', str(out), '--method', 'confident-stop']
        assert ludo([*argv, '--artifacts', str(art)]) == 0
        data = json.loads(out.read_text())
        want = evaluate(tuned, tables, config, episodes=EPISODES, seed=SEED, cyclic=True)
        same(data['replay'][PART], want.summary())
        assert data['replay'][PART]['tau'] == extra['tau']
    finally:
        import shutil

        shutil.rmtree(cache_dir(art, SPLIT, 'train'))  # the module's other tests see test only
