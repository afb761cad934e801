"""`ludo run`'s plan without starting it: the per-run params file is YAML that ROS reads back."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from ludo_bringup import cli
from ludo_bringup.run import RECORDER, graph_for


def test_the_recorders_params_file_reads_back_as_written(tmp_path: Path) -> None:
    record = tmp_path / 'yes: true #1.mcap'  # YAML-looking text must stay a string
    (tmp_path / 'w').mkdir()  # --data must exist (checked while parsing)
    args = cli.build_parser(only='run').parse_args(
        [
            'run',
            '--data',
            str(tmp_path / 'w'),
            '--artifacts',
            'on',
            '--method',
            'passive',
            '--record',
            str(record),
        ]  # fmt: skip
    )
    plan = graph_for(args)
    cmd = plan.command(RECORDER, tmp_path)
    path = Path(cmd[cmd.index('--params-file', cmd.index('--params-file') + 1) + 1])
    back = yaml.safe_load(path.read_text())
    assert back == {RECORDER.name: {'ros__parameters': plan.files[RECORDER.name]}}
    params = back[RECORDER.name]['ros__parameters']
    assert params['output'] == str(record)
    meta = json.loads(params['metadata'])
    assert meta['artifacts'] == {'path': 'on'} and meta['dataset_root'] == str(tmp_path / 'w')
