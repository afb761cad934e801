"""One declaration per node parameter (issue 23, item 2), and everything derived from it.

Each node's ``NodeParams`` (in its pure core) is the one home of its parameters. The committed
``<pkg>/config/<node>.yaml`` files must equal the YAML generated from it (regenerate them with
``python tests/test_node_params.py --write``), every node's ``--help`` lists every parameter,
and every value ``ludo run`` gives a node (its flags' defaults and other values) is one the
node declares, of the declared type and within the declared bounds.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from ludo_bridge.bridge import BRIDGE_PARAMS
from ludo_bridge.live_view import VIEW_PARAMS
from ludo_bridge.recorder import RECORDER_PARAMS
from ludo_msgs_py.echo_node import ECHO_PARAMS
from ludo_msgs_py.params import EXECUTOR, NodeParams, Param
from ludo_perception.detection_core import DETECTION_PARAMS
from ludo_perception.perception_params import PERCEPTION_PARAMS
from ludo_policy.policy_core import POLICY_PARAMS
from ludo_sim.replay import REPLAY_PARAMS

SRC = Path(__file__).resolve().parents[1] / 'ros2_ws' / 'src'

# (declaration, where it lives, its YAML under SRC, the node module whose --help lists it,
# lines of the YAML's header after the generated first one)
CONFIGS: tuple[tuple[NodeParams, str, str, str, tuple[str, ...]], ...] = (
    (
        REPLAY_PARAMS,
        'ludo_sim.replay.REPLAY_PARAMS',
        'ludo_sim/config/replay_sim.yaml',
        'ludo_sim.replay_node',
        ("`-p replay_sim.NAME=VALUE` (ludo run) overrides any entry.",),
    ),
    (
        PERCEPTION_PARAMS,
        'ludo_perception.perception_params.PERCEPTION_PARAMS',
        'ludo_perception/config/perception.yaml',
        'ludo_perception.perception_node',
        (),
    ),
    (
        DETECTION_PARAMS,
        'ludo_perception.detection_core.DETECTION_PARAMS',
        'ludo_perception/config/detection.yaml',
        'ludo_perception.detection_node',
        (),
    ),
    (
        POLICY_PARAMS,
        'ludo_policy.policy_core.POLICY_PARAMS',
        'ludo_policy/config/policy.yaml',
        'ludo_policy.policy_node',
        (
            "The episode parameters must match the replay_sim's (`ludo run` sets both from the "
            'same flags).',
        ),
    ),
    (
        BRIDGE_PARAMS,
        'ludo_bridge.bridge.BRIDGE_PARAMS',
        'ludo_bridge/config/mavlink_bridge.yaml',
        'ludo_bridge.bridge_node',
        ('`ludo run --vehicle` sets connection_url and data_root; see ludo_bridge/README.md.',),
    ),
    (
        RECORDER_PARAMS,
        'ludo_bridge.recorder.RECORDER_PARAMS',
        'ludo_bridge/config/recorder.yaml',
        'ludo_bridge.recorder_node',
        (
            '`ludo run --record FILE` starts it with this file and output, metadata; see '
            '../RECORDING.md.',
        ),
    ),
    (
        VIEW_PARAMS,
        'ludo_bridge.live_view.VIEW_PARAMS',
        'ludo_bridge/config/foxglove_view.yaml',
        'ludo_bridge.live_view_node',
        ('`ludo run --foxglove [HOST:]PORT` starts it with this file and host, port.',),
    ),
)
NODE_USAGES = (*((c[0], c[3]) for c in CONFIGS), (ECHO_PARAMS, 'ludo_msgs_py.echo_node'))


def generated(params: NodeParams, home: str, notes: tuple[str, ...]) -> str:
    header = (
        f'{params.node} node defaults, generated from {home}',
        '(edit that, then run `python tests/test_node_params.py --write`). Override with',
        '--ros-args -p NAME:=VALUE or another --params-file; every node also takes `executor`',
        '(single | events).',
        *notes,
    )
    return params.yaml_text(header)


@pytest.mark.parametrize(
    'params,home,path,module,notes', CONFIGS, ids=[c[0].node for c in CONFIGS]
)
def test_committed_yaml_is_the_generated_one(
    params: NodeParams, home: str, path: str, module: str, notes: tuple[str, ...]
) -> None:
    committed = (SRC / path).read_text(encoding='utf-8')
    assert committed == generated(params, home, notes), (
        f'{path} differs from {home}: run `python tests/test_node_params.py --write`'
    )
    values = yaml.safe_load(committed)[params.node]['ros__parameters']
    assert values == {p.name: p.default for p in params if p.in_yaml}
    assert all(p.problem(p.default) is None for p in params if p.default is not None)


@pytest.mark.parametrize('params,module', NODE_USAGES, ids=[u[0].node for u in NODE_USAGES])
def test_help_lists_every_parameter(params: NodeParams, module: str) -> None:
    import importlib

    usage = importlib.import_module(module).USAGE
    assert params.usage() in usage
    for p in params:
        assert f'  {p.name} ' in usage


def test_a_value_out_of_bounds_is_one_line_naming_it() -> None:
    assert REPLAY_PARAMS.problems({'episodes': 0, 'gamma': 1.5, 'part': 'all', 'seed': 3}) == [
        'parameter episodes: 0 must be >= 1',
        'parameter gamma: 1.5 must be in [0, 1]',
        "parameter part: 'all' must be one of train, test",
    ]
    assert REPLAY_PARAMS.problems({'rate_hz': float('nan'), 'nope': 1}) == [
        'parameter rate_hz: nan must be >= 0',
        'parameter nope: node replay_sim has no such parameter',
    ]
    assert REPLAY_PARAMS.problems({'episodes': 2.0}) == [
        'parameter episodes: 2.0 is not of type int'
    ]
    hfov = DETECTION_PARAMS['hfov_deg']
    assert hfov.problem(178.9) is None and hfov.problem(179.0) is not None
    assert DETECTION_PARAMS.problems({'target_enu': None}) == []  # type-only, unset
    with pytest.raises(ValueError, match='declared twice'):
        NodeParams('x', (Param('a', 1, ''), Param('a', 2, '')))


def test_a_runtime_update_with_a_bad_value_is_refused_naming_it() -> None:
    """What the replay, policy and echo nodes' on-set-parameters callbacks answer."""
    from types import SimpleNamespace

    from ludo_msgs_py.node_main import refuse_invalid

    def update(**values: Any) -> list[Any]:
        return [SimpleNamespace(name=k, value=v) for k, v in values.items()]

    refused = refuse_invalid(update(rate_hz=-1.0, episodes=0), REPLAY_PARAMS)
    assert refused is not None and not refused.successful
    assert refused.reason == (
        'parameter rate_hz: -1.0 must be >= 0; parameter episodes: 0 must be >= 1'
    )
    assert refuse_invalid(update(rate_hz=5.0), REPLAY_PARAMS) is None
    assert refuse_invalid(update(epsilon=0.5), POLICY_PARAMS) is None
    assert refuse_invalid(update(max_count=-1), ECHO_PARAMS) is not None


def _plan(*argv: str) -> Any:
    from ludo_bringup import run
    from ludo_msgs_py.cli_types import inputs_unchecked

    parser = argparse.ArgumentParser()
    run.register(parser.add_subparsers())
    with inputs_unchecked():  # the plan of `--data ROOT`, not whether ROOT exists
        return run, parser.parse_args(['run', *argv])


def test_every_ros_node_of_ludo_run_names_its_declaration_and_yaml() -> None:
    from ludo_bringup import run

    by_node = {c[0].node: c for c in CONFIGS}
    for spec in run.NODES_BY_NAME.values():
        if not spec.ros:
            assert spec.parameters() is None
            continue
        params, _home, path, _module, _notes = by_node[spec.name]
        assert spec.parameters() is params
        assert path == f'{spec.package}/config/{spec.config}'


def test_every_node_executable_is_named_after_its_node() -> None:
    """One scheme: a ROS node's console script, its ``ludo run`` row and its ``--help`` all say
    the node's name (``policy``, not ``policy_node``)."""
    import importlib
    from importlib.metadata import entry_points

    from ludo_bringup import run

    scripts = [
        ep
        for ep in entry_points(group='console_scripts')
        if ep.module.startswith('ludo_') and ep.module.endswith('_node')
    ]
    assert len(scripts) >= 7, [ep.name for ep in scripts]
    for ep in scripts:
        module = importlib.import_module(ep.module)
        assert getattr(module, 'NODE_NAME', ep.name) == ep.name, ep.value
        assert module.USAGE.startswith(f'usage: {ep.name} '), ep.value
    names = {ep.name for ep in scripts}
    for spec in run.NODES_BY_NAME.values():
        assert spec.executable == spec.name, spec
        assert not spec.ros or spec.name in names, spec


def test_a_misspelt_override_is_refused_before_anything_starts() -> None:
    run, args = _plan('--method', 'passive', '-p', 'replay_sim.rate_hx=5')
    with pytest.raises(ValueError, match=r"replay_sim has no parameter 'rate_hx' \(it has "):
        run.check_overrides(args)
    for good in ('replay_sim.rate_hz=5', 'policy.executor=single', 'vehicle_emulator.x=1'):
        run.check_overrides(_plan('--method', 'passive', '-p', good)[1])


# what `ludo run` gives a node on purpose that differs from the node's own default
DELIBERATE = {
    ('replay_sim', 'min_observation_subscribers'),  # perception, policy + listeners
    ('replay_sim', 'min_result_subscribers'),  # ludo run itself + listeners
    ('replay_sim', 'policy_name'),
    ('replay_sim', 'motion'),  # vehicle with --vehicle
    ('mavlink_bridge', 'connection_url'),
    ('mavlink_bridge', 'data_root'),
    ('foxglove_view', 'port'),
    ('mcap_recorder', 'output'),
    ('mcap_recorder', 'metadata'),
}


@pytest.mark.parametrize(
    'argv',
    [
        ['--method', 'passive'],
        [
            '--method',
            'forward',
            '--vehicle',
            'udpout:127.0.0.1:14999',
            '--record',
            'x.mcap',
            '--foxglove',
            '127.0.0.1:8799',
            '--data',
            'ROOT',
            '--rate',
            '5',
            '--epsilon',
            '0.1',
            '--split',
            '2',
            '--part',
            'train',
            '--episodes',
            '7',
            '--t-max',
            '3',
            '--gamma',
            '0.5',
            '--boxes',
            'detector',
        ],
    ],
)
def test_ludo_run_gives_each_node_only_declared_valid_values(argv: list[str]) -> None:
    run, args = _plan(*argv)
    plan = run.graph_for(args)
    defaults = argv == ['--method', 'passive']
    for spec in plan.nodes:
        if not spec.ros:
            continue
        params = spec.parameters()
        given = {**plan.params.get(spec.name, {}), **plan.files.get(spec.name, {})}
        executor = given.pop(EXECUTOR.name, None)
        assert executor is None or EXECUTOR.problem(executor) is None
        assert params.problems(given) == [], spec.name
        if defaults:  # the flags' defaults are the nodes' own
            differ = {
                k: (v, params[k].default)
                for k, v in given.items()
                if v != params[k].default and (spec.name, k) not in DELIBERATE
            }
            assert not differ, f'{spec.name}: ludo run defaults differ from the node: {differ}'


def test_ludo_run_episode_flags_default_to_the_declarations() -> None:
    run, args = _plan('--method', 'passive')
    for name in ('episodes', 'split', 'part', 'seed', 't_max', 'max_range', 'oob', 'gamma'):
        assert getattr(args, name) == REPLAY_PARAMS[name].default == POLICY_PARAMS[name].default
    assert args.rate == REPLAY_PARAMS['rate_hz'].default
    assert args.epsilon == POLICY_PARAMS['epsilon'].default
    assert args.artifacts == REPLAY_PARAMS['artifacts'].default


def write() -> None:
    for params, home, path, _module, notes in CONFIGS:
        (SRC / path).write_text(generated(params, home, notes), encoding='utf-8')
        print(f'wrote {path}')


if __name__ == '__main__':
    if sys.argv[1:] != ['--write']:
        sys.exit('usage: python tests/test_node_params.py --write')
    write()
