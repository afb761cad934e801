"""The recorder core, `ludo bag info`, `ludo bag recover` and `ludo bag eval` without DDS.

Bags are written by ``McapRecorder`` from a synthetic run (messages serialised with rclpy) and read
back with independent readers (rosbags and mcap_ros2's decoder) whose decoded values are compared
with what was written, never raw CDR (STYLE.md, "Logs and bags").
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from ludo_bridge import bag as bagmod
from ludo_bridge import eval_bag
from ludo_bridge.recorder import (
    BagError,
    McapRecorder,
    message_definition,
    metadata_from_json,
    run_metadata,
)
from ludo_bridge.recorder_load import synthetic_run
from ludo_bringup.cli import main as ludo
from ludo_msgs_py.records import EpisodeResult
from ludo_msgs_py.testing import plain
from ludo_msgs_py.topics import CAMERA_IMAGE, EPISODE_RESULT, POLICY_DECISION, TOPICS

SEED, EPISODES, PX = 3, 7, 48


def qos_of(row) -> dict:
    spec = row.qos_spec
    return {
        'reliability': spec.reliability,
        'durability': spec.durability,
        'depth': spec.depth,
        'profile': row.qos,
    }


def write_bag(
    path: Path,
    run,
    topics=TOPICS,
    chunk_size: int = 16 * 1024,
    close: bool = True,
    metadata=None,
    replace: dict | None = None,
) -> McapRecorder:
    """The synthetic run written by the core; ``replace`` swaps the text of String messages."""
    from std_msgs.msg import String

    meta = run_metadata(config=run.config) if metadata is None else metadata
    rec = McapRecorder(path, chunk_size=chunk_size, flush_period_s=0, metadata=meta)
    names = {t.name for t in topics}
    for row in topics:
        rec.add_topic(row.name, row.msg_type, qos_of(row))
    for i, (name, msg) in enumerate(run.messages):
        if name not in names:
            continue
        if replace and isinstance(msg, String) and msg.data in replace:
            msg = String(data=replace[msg.data])
        rec.write_message(name, msg, log_time_ns=1_000_000_000 + i * 1_000_000)
    if close:
        rec.close()
    return rec


@pytest.fixture(scope='module')
def run():
    return synthetic_run(SEED, EPISODES, image_px=PX)


@pytest.fixture
def bag(tmp_path, run) -> Path:
    path = tmp_path / 'run.mcap'
    write_bag(path, run)
    return path


# --- the writer ------------------------------------------------------------------------------
def test_schema_is_the_full_concatenated_definition_from_the_installed_msg_files() -> None:
    text = message_definition('sensor_msgs/msg/CameraInfo')
    share = Path(os.sys.prefix) / 'share'
    top = (share / 'sensor_msgs/msg/CameraInfo.msg').read_text()
    assert text.startswith(top.rstrip())
    sections = text.split('=' * 80 + '\n')
    names = [s.splitlines()[0] for s in sections[1:]]
    assert names == [
        'MSG: std_msgs/Header',
        'MSG: builtin_interfaces/Time',
        'MSG: sensor_msgs/RegionOfInterest',
    ]
    assert (share / 'builtin_interfaces/msg/Time.msg').read_text().rstrip() in text
    with pytest.raises(ValueError, match='no Nope.msg'):
        message_definition('std_msgs/msg/Nope')


def test_rosbags_decodes_every_message_equal_to_what_was_written(bag, run) -> None:
    from rosbags.highlevel import AnyReader

    expected: dict[str, list] = {}
    for name, msg in run.messages:
        expected.setdefault(name, []).append(plain(msg))
    got: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {
            t.name: t.msg_type for t in TOPICS
        }
        for conn, _t, raw in reader.messages():
            got.setdefault(conn.topic, []).append(plain(reader.deserialize(raw, conn.msgtype)))
    assert {k: len(v) for k, v in got.items()} == run.counts()
    for name in expected:
        assert got[name] == expected[name], name
    image = got[CAMERA_IMAGE.name][0]
    assert (image['height'], image['width'], image['encoding']) == (PX, PX, 'rgb8')


def test_mcap_ros2_decoder_reads_the_records_and_the_summary_counts(bag, run) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(bag, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert reader.get_header().profile == 'ros2'
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
        counts = {
            summary.channels[cid].topic: n
            for cid, n in summary.statistics.channel_message_counts.items()
        }
        assert counts == run.counts()
        assert summary.statistics.chunk_count > 5  # small chunks: a crash loses little
        assert {ci.compression for ci in summary.chunk_indexes} == {'zstd'}
        texts = [
            m.data for _s, _c, _m, m in reader.iter_decoded_messages(topics=[EPISODE_RESULT.name])
        ]
        assert [EpisodeResult.from_json(t) for t in texts] == run.episodes
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    assert json.loads(meta['ludo.run.config']['json']) == run.config
    assert meta['ludo.recorder']['format_version'] == '1'
    assert 'mcap' in meta['ludo.run.versions'] and meta['ludo.run.git']['commit']


def test_run_metadata_hashes_checkpoints_and_fingerprints_the_dataset(tmp_path) -> None:
    import hashlib

    ckpt = tmp_path / 'classifier.pt'
    ckpt.write_bytes(b'weights' * 100)
    data = tmp_path / 'data'
    (data / 'a').mkdir(parents=True)
    (data / 'a' / 'x.json').write_text('{}')
    meta = metadata_from_json(
        json.dumps(
            {
                'config': {'episodes': 3},
                'checkpoints': {'classifier': str(ckpt)},
                'dataset_root': str(data),
                'operator': {'name': 'ci'},
            }
        )
    )
    assert (
        meta['ludo.run.checkpoints']['classifier.sha256']
        == hashlib.sha256(ckpt.read_bytes()).hexdigest()
    )
    first = meta['ludo.run.dataset']['fingerprint']
    (data / 'a' / 'y.json').write_text('{"more": 1}')
    assert run_metadata(dataset_root=data)['ludo.run.dataset']['fingerprint'] != first
    assert json.loads(meta['ludo.run.config']['json']) == {'episodes': 3}
    assert meta['ludo.run.operator'] == {'name': 'ci'}
    for bad, match in (
        ('[1]', 'expected a JSON object'),
        ('{"x": 3}', r'metadata\.x: expected an object'),
        ('{nope', 'not valid JSON'),
    ):
        with pytest.raises(ValueError, match=match):
            metadata_from_json(bad)


def test_recorder_refuses_to_overwrite_and_unknown_topics(tmp_path) -> None:
    path = tmp_path / 'r.mcap'
    path.write_bytes(b'old')
    with pytest.raises(BagError, match='exists'):
        McapRecorder(path)
    assert path.read_bytes() == b'old'
    with McapRecorder(path, overwrite=True) as rec:
        with pytest.raises(BagError, match='not registered'):
            rec.write('/ludo/nope', b'\x00\x01\x00\x00')
    with pytest.raises(ValueError, match='compression'):
        McapRecorder(tmp_path / 'c.mcap', compression='gzip')


# --- bag info ---------------------------------------------------------------------------------
def test_bag_info_lists_topics_counts_duration_episodes_and_metadata(bag, run, capsys) -> None:
    assert ludo(['bag', 'info', str(bag)]) == 0
    out = capsys.readouterr().out
    for row in TOPICS:
        line = next(x for x in out.splitlines() if f'Topic: {row.name} ' in x)
        assert f'Type: {row.msg_type}' in line and f'Count: {run.counts()[row.name]:>6}' in line
    assert f'Messages:          {len(run.messages)}' in out
    assert f'Duration:          {(len(run.messages) - 1) * 1e-3:.9f}s' in out
    oob = sum(e.out_of_bounds for e in run.episodes)
    reco = sum(e.recognised for e in run.episodes if not e.out_of_bounds)
    assert f'Episodes:          {EPISODES} (episode 0..{EPISODES - 1}' in out
    assert f'recognised {reco}/{EPISODES - oob} counted, out of bounds {oob}' in out
    assert 'ludo.run.config:' in out and '"t_max": 4' in out
    assert ludo(['bag', 'info', '--json', str(bag)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data['episodes']['count'] == EPISODES and data['messages'] == len(run.messages)
    assert {t['topic']: t['count'] for t in data['topics']} == run.counts()


@pytest.mark.parametrize('command', [['bag', 'info'], ['bag', 'eval']])
def test_bad_inputs_give_one_line_errors_naming_the_file(tmp_path, bag, command, capsys) -> None:
    missing = tmp_path / 'missing.mcap'
    text = tmp_path / 'notes.mcap'
    text.write_text('this is not a bag\n')
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(bag.read_bytes()[: bag.stat().st_size // 2])
    for path, code, words in (
        (missing, 2, 'no such file'),
        (tmp_path, 2, 'without metadata.yaml, not a bag'),
        (text, 1, 'not an MCAP file'),
        (cut, 1, 'ludo bag recover'),
    ):
        assert ludo([*command, str(path)]) == code, path
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and str(path) in err and words in err, err


# --- bag recover ------------------------------------------------------------------------------
def _stream_messages(path: Path) -> list[tuple[str, int, bytes]]:
    """Messages of a bag read in file order by mcap's plain stream reader (no summary needed)."""
    from mcap.exceptions import EndOfFile
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    out, topics = [], {}
    with open(path, 'rb') as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    out.append((topics[record.channel_id], record.log_time, record.data))
        except EndOfFile:
            pass
    return out


def test_recover_restores_every_finished_chunk_of_a_cut_file(tmp_path, run, capsys) -> None:
    from rosbags.highlevel import AnyReader

    full = tmp_path / 'full.mcap'
    rec = write_bag(full, run, close=False)
    rec.flush()
    size_at_flush = full.stat().st_size  # everything so far is in finished chunks
    del rec  # never closed: no summary, no footer (a SIGKILL)
    written = _stream_messages(full)
    assert len(written) == len(run.messages)
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(full.read_bytes()[: size_at_flush * 3 // 4])  # cut inside a chunk, too
    fixed = tmp_path / 'fixed.mcap'
    assert ludo(['bag', 'recover', str(cut), str(fixed)]) == 0
    assert 'recovered' in capsys.readouterr().out
    kept = _stream_messages(fixed)
    assert 0 < len(kept) < len(written)
    assert kept == written[: len(kept)]  # a prefix, in order, byte-identical payloads
    with AnyReader([fixed]) as reader:  # a complete file: the summary-based reader opens it
        decoded = [
            (c.topic, plain(reader.deserialize(raw, c.msgtype)))
            for c, _t, raw in reader.messages()
        ]
    expected = [(name, plain(msg)) for name, msg in run.messages[: len(kept)]]
    assert decoded == expected
    info = bagmod.bag_info(fixed)
    assert bagmod.RECOVER_RECORD in info.metadata and info.messages == len(kept)
    assert ludo(['bag', 'recover', str(cut), str(fixed)]) == 2  # exists
    assert 'exists' in capsys.readouterr().err
    assert ludo(['bag', 'recover', str(cut), str(cut)]) == 2
    assert ludo(['bag', 'recover', str(tmp_path / 'nope.mcap'), str(tmp_path / 'o.mcap')]) == 2


def test_recover_skips_a_chunk_whose_crc_fails(tmp_path, run) -> None:
    full = tmp_path / 'full.mcap'
    # 1 image/chunk
    write_bag(full, run, topics=[t for t in TOPICS if t.name == CAMERA_IMAGE.name], chunk_size=1)
    data = bytearray(full.read_bytes())
    # flip a byte in the middle of the file: inside some image chunk's compressed data
    data[len(data) // 2] ^= 0xFF
    broken = tmp_path / 'broken.mcap'
    broken.write_bytes(bytes(data))
    report = bagmod.recover(broken, tmp_path / 'fixed.mcap')
    assert report.bad_chunks == 1 and report.complete_source
    assert report.messages == run.counts()[CAMERA_IMAGE.name] - 1


# --- bag eval ---------------------------------------------------------------------------------
def expected_result(run):
    """EvalResult of the synthetic run's truth (its own rewards), the reference for bag eval."""
    from ludo_policy.evaluate import EvalResult
    from ludo_sim.aod.reward import PAPER_REWARD, discounted

    oob = np.array([e.out_of_bounds for e in run.episodes])
    disc = np.array([discounted(r, PAPER_REWARD) for r in run.rewards])
    und = np.array([sum(r) for r in run.rewards])
    reco = np.array([e.recognised for e in run.episodes])
    dist = np.array([e.distance for e in run.episodes])
    counted = ~oob
    return EvalResult(
        len(oob),
        int(counted.sum()),
        int(oob.sum()),
        disc[counted],
        und[counted],
        reco[counted],
        dist[counted],
    )


def test_eval_bag_reproduces_the_runs_metrics_and_json_layout(bag, run, tmp_path, capsys) -> None:
    from ludo_policy.cli import format_table

    out_json = tmp_path / 'eval.json'
    assert ludo(['bag', 'eval', str(bag), '--json', str(out_json), '--records']) == 0
    out = capsys.readouterr().out
    truth = expected_result(run).summary()
    data = json.loads(out_json.read_text())
    got = data['test']
    for key, value in truth.items():
        assert (
            got[key] == pytest.approx(value, abs=1e-12) if value is not None else got[key] is None
        ), key
    strict = np.array(
        [e.recognised and not e.out_of_bounds for e in run.episodes], dtype=float
    ).mean()
    assert got['strict_recognition_rate'] == pytest.approx(strict)
    assert format_table('synthetic', {'test': got}) in out
    assert data['config']['t_max'] == 4 and data['config']['episodes'] == EPISODES
    assert data['bag']['checks']['agree'] is True
    assert data['bag']['checks']['checked_episodes']['decisions'] == EPISODES
    assert [r['return'] for r in got['records']] == pytest.approx(
        [sum(0.9**t * x for t, x in enumerate(r)) for r in run.rewards]
    )
    assert 'check: results agree' in out


def test_eval_bag_detects_a_result_that_contradicts_its_decisions(tmp_path, run, capsys) -> None:
    victim = next(e for e in run.episodes if e.steps > 1 and not e.out_of_bounds)
    forged = EpisodeResult(**{**vars(victim), 'distance': victim.distance + 1})
    path = tmp_path / 'forged.mcap'
    write_bag(path, run, replace={victim.to_json(): forged.to_json()})
    assert ludo(['bag', 'eval', str(path)]) == 1
    out = capsys.readouterr().out
    assert 'check FAILED' in out and f'episode {victim.episode}' in out and 'distance' in out


def test_eval_bag_without_decisions_says_where_the_return_comes_from(
    tmp_path, run, capsys
) -> None:
    path = tmp_path / 'nodecisions.mcap'
    write_bag(path, run, topics=[t for t in TOPICS if t.name != POLICY_DECISION.name])
    out_json = tmp_path / 'e.json'
    assert ludo(['bag', 'eval', str(path), '--json', str(out_json)]) == 0
    data = json.loads(out_json.read_text())
    multi = any(e.steps > 1 for e in run.episodes)
    assert multi and data['test']['return'] is None
    assert data['test']['recognition_rate'] == pytest.approx(
        expected_result(run).summary()['recognition_rate']
    )
    assert 'unavailable' in capsys.readouterr().out


@pytest.mark.parametrize(
    'version, words', [(0, 'no upgrade from version 0 is known'), (2, 'written by a newer build')]
)
def test_eval_bag_on_another_record_schema_version_says_why(
    tmp_path, run, version, words, capsys
) -> None:
    first = run.episodes[0]
    old = json.dumps({**first.to_dict(), 'schema_version': version}, separators=(',', ':'))
    path = tmp_path / f'v{version}.mcap'
    write_bag(path, run, replace={first.to_json(): old})
    assert ludo(['bag', 'eval', str(path)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and words in err
    assert f'EpisodeResult schema_version {version}' in err


def test_eval_bag_upgrades_a_record_when_an_upgrade_is_registered(
    tmp_path, run, monkeypatch, capsys
) -> None:
    """The upgrade path itself: a made-up version 0 that spelled 'return' as 'ret'."""
    first = run.episodes[0]
    v0 = first.to_dict()
    v0['schema_version'] = 0
    v0['ret'] = v0.pop('return')
    monkeypatch.setitem(
        eval_bag.UPGRADES,
        ('EpisodeResult', 0),
        lambda d: {
            **{k: v for k, v in d.items() if k != 'ret'},
            'return': d['ret'],
            'schema_version': 1,
        },
    )
    path = tmp_path / 'v0.mcap'
    write_bag(path, run, replace={first.to_json(): json.dumps(v0)})
    out_json = tmp_path / 'e.json'
    assert ludo(['bag', 'eval', str(path), '--json', str(out_json)]) == 0
    got = json.loads(out_json.read_text())['test']
    assert got['return'] == pytest.approx(expected_result(run).summary()['return'])
    assert not math.isnan(got['return'])


def test_bag_info_and_eval_bag_read_an_mcap_written_by_rosbags(tmp_path, run, capsys) -> None:
    """Another writer (rosbags' rosbag2 MCAP writer, its own CDR serialiser), no LUDO metadata."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    String = store.types['std_msgs/msg/String']
    out = tmp_path / 'rosbags_run'
    wanted = {EPISODE_RESULT.name, POLICY_DECISION.name}
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {
            name: writer.add_connection(name, 'std_msgs/msg/String', typestore=store)
            for name in sorted(wanted)
        }
        for i, (name, msg) in enumerate(run.messages):
            if name in wanted:
                writer.write(
                    conns[name],
                    1_000_000_000 + i * 1_000_000,
                    store.serialize_cdr(String(data=msg.data), 'std_msgs/msg/String'),
                )
    (path,) = out.glob('*.mcap')
    assert ludo(['bag', 'info', str(path)]) == 0
    text = capsys.readouterr().out
    assert 'not a LUDO recorder file' in text and f'Episodes:          {EPISODES} ' in text
    assert ludo(['bag', 'info', str(out)]) == 0  # rosbags' bag directory, through its YAML
    assert 'its counts agree with the file' in capsys.readouterr().out
    result = tmp_path / 'e.json'
    assert ludo(['bag', 'eval', str(path), '--json', str(result)]) == 0
    assert 'paper defaults' in capsys.readouterr().out
    got = json.loads(result.read_text())['test']
    for key, value in expected_result(run).summary().items():
        assert (
            got[key] == pytest.approx(value, abs=1e-12) if value is not None else got[key] is None
        ), key


def test_eval_bag_names_an_episode_whose_decisions_the_recorder_missed(
    tmp_path, run, capsys
) -> None:
    """A recorder that subscribed late misses the first
    decisions: that episode, and only it, is named."""
    from ludo_bridge.recorder_load import synthetic_run

    late = synthetic_run(SEED, EPISODES, image_px=PX)
    k = next(i for i, e in enumerate(late.episodes) if e.steps > 1)
    first, before = late.episodes[k], late.episodes[k - 1].stamp_ns if k else -1
    late.messages = [
        (n, m)
        for n, m in late.messages
        if not (
            n == POLICY_DECISION.name and before < json.loads(m.data)['stamp_ns'] <= first.stamp_ns
        )
    ]
    path = tmp_path / 'late.mcap'
    write_bag(path, late)
    out_json = tmp_path / 'e.json'
    assert ludo(['bag', 'eval', str(path), '--json', str(out_json)]) == 1
    out = capsys.readouterr().out
    problems = json.loads(out_json.read_text())['bag']['checks']['problems']
    assert problems == [
        f'episode {first.episode} ({first.env_id}/{first.target_id}): the decisions of steps '
        f'{list(range(first.steps))} (of {first.steps}) are not in the bag (the recorder was not '
        f'subscribed yet, or they were dropped)'
    ]
    assert (
        'return from unavailable' in out
        and json.loads(out_json.read_text())['test']['return'] is None
    )


def test_eval_bag_notes_a_policy_name_mismatch_without_failing(tmp_path, run, capsys) -> None:
    """`ludo run --policy RUN/` named results 'learned'
    and decisions 'wmpl': a label, not a metric."""
    victim = next(e for e in run.episodes if e.steps > 1)
    renamed = EpisodeResult(**{**vars(victim), 'policy': 'learned'})
    path = tmp_path / 'renamed.mcap'
    write_bag(path, run, replace={victim.to_json(): renamed.to_json()})
    assert ludo(['bag', 'eval', str(path)]) == 0
    out = capsys.readouterr().out
    assert (
        f"note: episode {victim.episode} " in out
        and "'learned'" in out
        and 'check: results agree' in out
    )


# --- rosbag2 bag directories (--record DIR) ---------------------------------------------------
def test_a_directory_path_records_a_rosbag2_bag_that_rosbags_reader_opens(tmp_path, run) -> None:
    """rosbags' Reader opens the directory as its docs say (``Reader(path)``), with no option
    chosen for us: every topic, its count and offered QoS from metadata.yaml, every message
    deserialised by rosbags' own typestore, equal to what was written."""
    import yaml
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    bag_dir = tmp_path / 'run1'
    write_bag(bag_dir, run)
    assert sorted(p.name for p in bag_dir.iterdir()) == ['metadata.yaml', 'run1_0.mcap']
    typestore = get_typestore(Stores.LATEST)
    expected: dict[str, list] = {}
    for name, msg in run.messages:
        expected.setdefault(name, []).append(plain(msg))
    got: dict[str, list] = {}
    with Reader(bag_dir) as reader:
        assert reader.message_count == len(run.messages)
        assert reader.start_time == 1_000_000_000
        assert reader.duration == (len(run.messages) - 1) * 1_000_000 + 1  # rosbags: inclusive
        by_topic = {c.topic: c for c in reader.connections}
        assert {t: c.msgtype for t, c in by_topic.items()} == {r.name: r.msg_type for r in TOPICS}
        assert {t: c.msgcount for t, c in by_topic.items()} == run.counts()
        for row in TOPICS:
            (qos,) = by_topic[row.name].ext.offered_qos_profiles
            assert qos.reliability.name.lower() == row.qos_spec.reliability
            assert qos.durability.name.lower() == row.qos_spec.durability
            assert qos.depth == row.qos_spec.depth
        for conn, _t, raw in reader.messages():
            msg = typestore.deserialize_cdr(raw, conn.msgtype)
            got.setdefault(conn.topic, []).append(plain(msg))
    assert got == expected
    info = yaml.safe_load((bag_dir / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert (info['version'], info['storage_identifier']) == (9, 'mcap')
    assert info['relative_file_paths'] == ['run1_0.mcap']
    assert info['files'][0]['path'] == 'run1_0.mcap'
    assert info['files'][0]['message_count'] == info['message_count'] == len(run.messages)
    assert (info['compression_format'], info['compression_mode']) == ('', '')
    image = next(
        t['topic_metadata']
        for t in info['topics_with_message_count']
        if t['topic_metadata']['name'] == CAMERA_IMAGE.name
    )
    share = Path(os.sys.prefix) / 'share'
    image_json = json.loads((share / 'sensor_msgs/msg/Image.json').read_text())
    assert image['type_description_hash'] == image_json['type_hashes'][0]['hash_string']
    assert image['type_description_hash'].startswith('RIHS01_')


def test_bag_info_and_eval_bag_take_a_bag_directory_as_they_take_the_file(
    tmp_path, run, capsys
) -> None:
    bag_dir = tmp_path / 'run2'
    write_bag(bag_dir, run)
    assert ludo(['bag', 'info', str(bag_dir)]) == 0
    out = capsys.readouterr().out
    assert f'Bag directory:     {bag_dir} (rosbag2 metadata.yaml: its counts agree' in out
    assert 'Files:             run2_0.mcap' in out
    assert f'Messages:          {len(run.messages)}' in out
    result = tmp_path / 'e.json'
    assert ludo(['bag', 'eval', str(bag_dir), '--json', str(result)]) == 0
    got = json.loads(result.read_text())['test']
    for key, value in expected_result(run).summary().items():
        assert (
            got[key] == pytest.approx(value, abs=1e-12) if value is not None else got[key] is None
        ), key
    bare = tmp_path / 'bare.mcap'  # a path ending in .mcap stays a bare file
    write_bag(bare, run)
    assert bare.is_file() and not (tmp_path / 'metadata.yaml').exists()
    from ludo_bridge.episode import load_any  # `ludo mission export --episode DIR:K`

    assert [load_any(bag_dir, k) for k in range(EPISODES)] == [
        load_any(bare, k) for k in range(EPISODES)
    ]


def test_bag_directories_refused_or_unreadable_say_so_in_one_line(tmp_path, run, capsys) -> None:
    existing = tmp_path / 'taken'
    existing.mkdir()
    with pytest.raises(BagError, match='taken: exists'):
        McapRecorder(existing)
    killed = tmp_path / 'killed'
    write_bag(killed, run, close=False)  # as a SIGKILL leaves it: no metadata.yaml yet
    broken = tmp_path / 'broken'
    write_bag(broken, run)
    (broken / 'metadata.yaml').write_text('rosbag2_bagfile_information: [\n')
    moved = tmp_path / 'moved'
    write_bag(moved, run)
    (moved / 'moved_0.mcap').rename(moved / 'elsewhere.mcap')
    for path, words in (
        (killed, f'ludo bag recover {killed / "killed_0.mcap"} FIXED.mcap'),
        (broken, 'metadata.yaml: not readable as YAML'),
        (moved, 'relative_file_paths'),
    ):
        for command in (['bag', 'info'], ['bag', 'eval']):
            assert ludo([*command, str(path)]) == 2, (command, path)
            err = capsys.readouterr().err.strip()
            assert len(err.splitlines()) == 1 and str(path) in err and words in err, err
