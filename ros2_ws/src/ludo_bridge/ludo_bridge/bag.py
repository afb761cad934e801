"""``ludo bag info`` and ``ludo bag recover``: look
into a run's MCAP file, and repair a killed one (``bag play``: ``bag_play``; ``bag eval``:
``eval_bag``).

Reading is done with the ``mcap`` library and decoding of the JSON record topics with
``mcap_ros2``'s decoder built from the schema stored in the file, so neither needs rclpy nor the
message packages of the build that wrote the bag.

- ``info`` reads the summary section (statistics, channels, chunk and metadata indexes), like
  ``ros2 bag info``, then the ``/ludo/episode/result`` records and the run metadata. A file
  without a summary (the recorder was killed) is reported as such, with the recover command.
- ``recover`` is the mcap tool's ``recover`` done with the Python library's stream reader: it
  reads records in file order, keeps every chunk whose CRC checks and every schema, channel,
  metadata and attachment record, stops at the first record the truncation cut, and writes them
  all to a new, complete file (summary and index rebuilt). What is lost is the chunk being built
  when the writer died and any chunk whose CRC fails.
"""

from __future__ import annotations

import argparse
import json
import struct
from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator

from ludo_bridge.bag_file import (
    BagInputError,
    check_input,
    read_metadata,
    read_summary,
    report_failure,
)
from ludo_bridge.recorder import META_RECORDER, PROFILE, BagError
from ludo_msgs_py.cli_types import EXIT_OK, EXIT_USAGE, STDOUT, add_json_or_stdout, fail

STOP_RECORD = 'ludo.recorder.stop'
RECOVER_RECORD = 'ludo.recover'


# --- reading ---------------------------------------------------------------------------------
@dataclass
class TopicInfo:
    topic: str
    msg_type: str
    count: int
    encoding: str
    qos: str | None = None


@dataclass
class BagInfo:
    path: Path
    size: int
    profile: str
    library: str
    start_ns: int
    end_ns: int
    messages: int
    chunks: int
    compression: list[str]
    topics: list[TopicInfo]
    metadata: dict[str, dict[str, str]]
    episodes: list[dict[str, Any]] = field(default_factory=list)
    episode_errors: list[str] = field(default_factory=list)
    bag_dir: Path | None = None  # the rosbag2 bag directory the file belongs to
    bag_dir_problems: list[str] = field(default_factory=list)  # metadata.yaml against the file

    @property
    def duration_s(self) -> float:
        return max(0, self.end_ns - self.start_ns) / 1e9

    @property
    def closed_cleanly(self) -> bool:
        return STOP_RECORD in self.metadata

    def to_json(self) -> dict[str, Any]:
        return {
            'path': str(self.path),
            'size': self.size,
            'profile': self.profile,
            'library': self.library,
            'start_ns': self.start_ns,
            'end_ns': self.end_ns,
            'duration_s': self.duration_s,
            'messages': self.messages,
            'chunks': self.chunks,
            'compression': self.compression,
            'topics': [vars(t) for t in self.topics],
            'metadata': self.metadata,
            'closed_cleanly': self.closed_cleanly,
            'recovered': RECOVER_RECORD in self.metadata,
            'episodes': episode_summary(self.episodes),
            'episode_errors': self.episode_errors,
            'bag_dir': str(self.bag_dir) if self.bag_dir else None,
            'bag_dir_problems': self.bag_dir_problems,
        }


def iter_strings(reader: Any, topics: list[str]) -> Iterator[tuple[str, int, str]]:
    """(topic, log_time, data) of the std_msgs/String messages of ``topics``, in log-time order."""
    for _schema, channel, message, decoded in reader.iter_decoded_messages(
        topics=topics, log_time_order=True
    ):
        yield channel.topic, message.log_time, decoded.data


def bag_info(path: str | Path, with_episodes: bool = True) -> BagInfo:
    """Everything ``ludo bag info`` prints (see the module docstring)."""
    from mcap.exceptions import McapError

    from ludo_msgs_py.topics import EPISODE_RESULT

    p = check_input(path)
    with open(p, 'rb') as f:
        reader, header, summary = read_summary(p, f)
        stats = summary.statistics
        topics = []
        for cid, channel in sorted(summary.channels.items()):
            schema = summary.schemas.get(channel.schema_id)
            qos = channel.metadata.get('ludo_qos')
            topics.append(
                TopicInfo(
                    channel.topic,
                    schema.name if schema else '(no schema)',
                    int(stats.channel_message_counts.get(cid, 0)),
                    channel.message_encoding,
                    qos,
                )
            )
        compression = sorted({ci.compression or 'none' for ci in summary.chunk_indexes})
        try:
            metadata = read_metadata(reader)
        except (McapError, struct.error, ValueError) as exc:
            raise BagError(f'{p}: cannot read the metadata records ({exc})') from None
        info = BagInfo(
            p,
            p.stat().st_size,
            header.profile,
            header.library,
            int(stats.message_start_time),
            int(stats.message_end_time),
            int(stats.message_count),
            int(stats.chunk_count),
            compression,
            topics,
            metadata,
        )
        if with_episodes and any(t.topic == EPISODE_RESULT.name and t.count for t in topics):
            info.episodes, info.episode_errors = read_episodes(reader, p)
    if Path(path).is_dir():
        info.bag_dir = Path(path)
        info.bag_dir_problems = _compare_bag_metadata(info)
    return info


def _compare_bag_metadata(info: BagInfo) -> list[str]:
    """Where a bag directory's metadata.yaml disagrees with its file's summary (counts)."""
    from ludo_bridge.rosbag2 import read_metadata

    meta = read_metadata(info.bag_dir)
    problems = []
    if meta.get('message_count') != info.messages:
        problems.append(
            f'metadata.yaml message_count {meta.get("message_count")} != {info.messages} in '
            f'{info.path.name}'
        )
    listed = {
        t.get('topic_metadata', {}).get('name'): t.get('message_count')
        for t in meta.get('topics_with_message_count') or []
    }
    for t in info.topics:
        if listed.get(t.topic) != t.count:
            problems.append(
                f'metadata.yaml {t.topic}: message_count {listed.get(t.topic)} != {t.count}'
            )
    return problems


def read_episodes(reader: Any, path: Path) -> tuple[list[dict[str, Any]], list[str]]:
    """The EpisodeResult records of a bag as dicts (wire keys), plus one error per bad message."""
    from ludo_msgs_py.records import EpisodeResult
    from ludo_msgs_py.topics import EPISODE_RESULT

    rows, errors = [], []
    try:
        for _topic, log_time, text in iter_strings(reader, [EPISODE_RESULT.name]):
            try:
                rows.append({**EpisodeResult.from_json(text).to_dict(), 'log_time': log_time})
            except ValueError as exc:
                errors.append(str(exc))
    except Exception as exc:  # a decoder failure on a damaged file: report, do not crash info
        errors.append(f'{path}: cannot decode {EPISODE_RESULT.name}: {type(exc).__name__}: {exc}')
    return rows, errors


def episode_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    if not rows:
        return {'count': 0}
    counted = [r for r in rows if not r['out_of_bounds']]
    return {
        'count': len(rows),
        'out_of_bounds': len(rows) - len(counted),
        'recognised': sum(1 for r in counted if r['recognised']),
        'policies': dict(Counter(r['policy'] for r in rows)),
        'environments': len({r['env_id'] for r in rows}),
        'episode_ids': [min(r['episode'] for r in rows), max(r['episode'] for r in rows)],
    }


def _when(ns: int) -> str:
    return (
        datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).strftime('%b %d %Y %H:%M:%S.%f')[:-3]
        + ' UTC'
    )


def _size(n: float) -> str:
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if n < 1024 or unit == 'GiB':
            return f'{n:.1f} {unit}' if unit != 'B' else f'{int(n)} B'
        n /= 1024
    return f'{n:.1f} GiB'


def format_info(info: BagInfo) -> str:
    """``ros2 bag info``-style text."""
    lines = [f'{"Files:":<19}{info.path.name}']
    if info.bag_dir is not None:
        state = '; '.join(info.bag_dir_problems) or 'its counts agree with the file'
        lines.append(f'{"Bag directory:":<19}{info.bag_dir} (rosbag2 metadata.yaml: {state})')
    lines += [
        f'{"Bag size:":<19}{_size(info.size)}',
        f'{"Storage id:":<19}mcap (profile '
        f'{info.profile or "-"}, written by {info.library or "-"})',
        f'{"Duration:":<19}{info.duration_s:.9f}s',
        f'{"Start:":<19}{_when(info.start_ns)} ({info.start_ns})'
        if info.messages
        else f'{"Start:":<19}-',
        f'{"End:":<19}{_when(info.end_ns)} ({info.end_ns})' if info.messages else f'{"End:":<19}-',
        f'{"Messages:":<19}{info.messages}',
        f'{"Chunks:":<19}{info.chunks} ({", ".join(info.compression) or "-"})',
    ]
    if RECOVER_RECORD in info.metadata:
        rec = info.metadata[RECOVER_RECORD]
        state = (
            f'recovered from {rec.get("source", "?")} ({rec.get("lost", "?")}; '
            f'{rec.get("bad_chunks", "0")} bad chunks)'
        )
    elif info.closed_cleanly:
        state = f'yes ({info.metadata[STOP_RECORD].get("reason", "?")})'
    elif META_RECORDER in info.metadata:
        state = 'summary present but no stop record'
    else:
        state = 'not a LUDO recorder file (no ludo.recorder metadata)'
    lines.append(f'{"Closed cleanly:":<19}{state}')
    width = max((len(t.topic) for t in info.topics), default=0)
    twidth = max((len(t.msg_type) for t in info.topics), default=0)
    for n, t in enumerate(info.topics):
        label = 'Topic information:' if n == 0 else ''
        lines.append(
            f'{label:<19}Topic: {t.topic:<{width}} | Type: {t.msg_type:<{twidth}} | '
            f'Count: {t.count:>6} | Serialization Format: {t.encoding}'
            + (f' | QoS: {t.qos}' if t.qos else '')
        )
    if not info.topics:
        lines.append(f'{"Topic information:":<19}-')
    ep = episode_summary(info.episodes)
    if ep['count']:
        policies = ', '.join(f'{k} {v}' for k, v in ep['policies'].items())
        counted = ep['count'] - ep['out_of_bounds']
        lines.append(
            f'{"Episodes:":<19}{ep["count"]} (episode '
            f'{ep["episode_ids"][0]}..{ep["episode_ids"][1]}; policy {policies}; '
            f'{ep["environments"]} environments)'
        )
        lines.append(
            f'{"":<19}recognised {ep["recognised"]}/{counted} '
            f'counted, out of bounds {ep["out_of_bounds"]}'
        )
    else:
        lines.append(f'{"Episodes:":<19}0')
    for err in info.episode_errors[:5]:
        lines.append(f'{"":<19}bad episode record: {err}')
    if len(info.episode_errors) > 5:
        lines.append(f'{"":<19}... {len(info.episode_errors) - 5} more bad episode records')
    lines.append('Metadata:' if info.metadata else f'{"Metadata:":<19}-')
    for name, values in info.metadata.items():
        lines.append(f'  {name}:')
        for key, value in values.items():
            shown = ' '.join(value.split()) if '\n' in value else value  # YAML: one line
            shown = shown if len(shown) <= 200 else shown[:197] + '...'
            lines.append(f'    {key}: {shown}')
    return '\n'.join(lines)


# --- recover ---------------------------------------------------------------------------------
@dataclass
class RecoverReport:
    source: Path
    target: Path
    messages: int
    per_topic: dict[str, int]
    chunks: int
    bad_chunks: int
    orphan_messages: int
    metadata: int
    complete_source: bool
    stopped_at: str

    def line(self) -> str:
        topics = ', '.join(f'{t} {n}' for t, n in self.per_topic.items())
        return (
            f'recovered {self.messages} messages in {self.chunks} chunks ({self.bad_chunks} bad '
            f'chunks, {self.orphan_messages} messages without channel) and {self.metadata} '
            f'metadata records from {self.source} into {self.target}; source {self.stopped_at}'
            + (f'\n  {topics}' if topics else '')
        )


def recover(source: str | Path, target: str | Path, overwrite: bool = False) -> RecoverReport:
    """Rewrite every intact record of ``source`` into a complete MCAP file ``target``."""
    src = check_input(source)
    dst = Path(target)
    if dst.exists() and dst.resolve() == src.resolve():
        raise BagInputError(f'{dst}: is the input file; write the recovered bag to a new file')
    if dst.is_dir():
        raise BagInputError(f'{dst}: is a directory, expected an .mcap file path')
    if dst.exists() and not overwrite:
        raise BagInputError(f'{dst}: exists (use --force to replace it)')
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + '.partial')
    with open(src, 'rb') as fin, open(tmp, 'wb') as fout:
        salvage = _Salvage(fout)
        salvage.read(fin)
        if not salvage.started:
            tmp.unlink(missing_ok=True)
            raise BagError(f'{src}: nothing recoverable (not even the MCAP header)')
        salvage.finish(src)
    tmp.replace(dst)
    counts = salvage.counts
    return RecoverReport(
        src,
        dst,
        counts['messages'],
        dict(salvage.per_topic),
        counts['chunks'],
        counts['bad_chunks'],
        counts['orphans'],
        counts['metadata'],
        salvage.complete,
        salvage.stopped,
    )


class _Salvage:
    """``recover``'s rewrite: every intact record read from a (possibly cut) MCAP stream goes
    to a new writer; ids are remapped, messages of unknown channels counted as orphans."""

    def __init__(self, fout: Any) -> None:
        from mcap.writer import CompressionType, Writer

        self.writer = Writer(fout, compression=CompressionType.ZSTD, chunk_size=1 << 20)
        self.started = False
        self.schemas: dict[int, int] = {}  # source id -> target id
        self.channels: dict[int, int] = {}
        self.topic_of: dict[int, str] = {}
        self.per_topic: Counter[str] = Counter()
        self.counts: Counter[str] = Counter()
        self.profile, self.library = PROFILE, ''
        self.complete = False
        self.stopped = 'ended before its footer (truncated)'

    def ensure_started(self) -> None:
        if not self.started:
            self.writer.start(
                profile=self.profile, library=self.library or 'ludo_bridge.bag recover'
            )
            self.started = True

    def take(self, record: Any) -> None:
        """A schema, channel or message record (from a chunk or outside one)."""
        from mcap.records import Channel, Message, Schema

        writer = self.writer
        if isinstance(record, Schema):
            if record.id not in self.schemas:
                self.ensure_started()
                self.schemas[record.id] = writer.register_schema(
                    record.name, record.encoding, record.data
                )
        elif isinstance(record, Channel):
            if record.id not in self.channels:
                self.ensure_started()
                sid = self.schemas.get(record.schema_id, 0) if record.schema_id else 0
                self.channels[record.id] = writer.register_channel(
                    record.topic, record.message_encoding, sid, dict(record.metadata)
                )
                self.topic_of[record.id] = record.topic
        elif isinstance(record, Message):
            cid = self.channels.get(record.channel_id)
            if cid is None:
                self.counts['orphans'] += 1
                return
            self.ensure_started()
            writer.add_message(
                cid, record.log_time, record.data, record.publish_time, record.sequence
            )
            self.per_topic[self.topic_of[record.channel_id]] += 1
            self.counts['messages'] += 1

    def read(self, fin: Any) -> None:
        """Take records until the stream ends or stops being readable (``self.stopped`` says
        how it ended)."""
        from mcap.exceptions import EndOfFile, McapError
        from mcap.stream_reader import StreamReader

        stream = StreamReader(fin, emit_chunks=True, record_size_limit=1 << 32)
        try:
            for record in stream.records:
                self._record(record)
        except EndOfFile:
            pass
        except (McapError, struct.error, ValueError, UnicodeDecodeError) as exc:
            self.stopped = f'stopped at an unreadable record ({type(exc).__name__}: {exc})'
        except Exception as exc:  # noqa: BLE001 - any reader failure ends the readable prefix
            self.stopped = f'stopped at an unreadable record ({type(exc).__name__}: {exc})'

    def _record(self, record: Any) -> None:
        from mcap.records import (
            Attachment,
            Channel,
            Chunk,
            DataEnd,
            Footer,
            Header,
            Message,
            Metadata,
            Schema,
        )
        from mcap.stream_reader import breakup_chunk

        if isinstance(record, Header):
            self.profile, self.library = record.profile, record.library
            self.ensure_started()
        elif isinstance(record, Chunk):
            try:
                inner = breakup_chunk(record, validate_crc=True)
            # CRC mismatch, cut or corrupt compressed data: skip the chunk
            except Exception:
                self.counts['bad_chunks'] += 1
                return
            self.counts['chunks'] += 1
            for item in inner:
                self.take(item)
        elif isinstance(record, (Schema, Channel, Message)):
            self.take(record)
        elif isinstance(record, Metadata):
            self.ensure_started()
            self.writer.add_metadata(record.name, dict(record.metadata))
            self.counts['metadata'] += 1
        elif isinstance(record, Attachment):
            self.ensure_started()
            self.writer.add_attachment(
                record.create_time, record.log_time, record.name, record.media_type, record.data
            )
        elif isinstance(record, DataEnd):
            self.stopped = 'had its data-end record (complete data section)'
        elif isinstance(record, Footer):
            self.complete = True
            self.stopped = 'was complete (footer present)'

    def finish(self, src: Path) -> None:
        """The recovery's own metadata record, then the summary and footer."""
        counts = self.counts
        lost = (
            'nothing lost' if self.complete else 'the chunk being written when it stopped is lost'
        )
        self.writer.add_metadata(
            RECOVER_RECORD,
            {
                'source': str(src),
                'messages': str(counts['messages']),
                'chunks': str(counts['chunks']),
                'bad_chunks': str(counts['bad_chunks']),
                'orphan_messages': str(counts['orphans']),
                'lost': lost,
                'source_state': self.stopped,
            },
        )
        self.writer.finish()


# --- CLI -------------------------------------------------------------------------------------
def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'bag',
        help='inspect, repair, play and evaluate MCAP run recordings',
        description='Inspect (info), repair (recover), serve to Foxglove (play) and evaluate '
        '(eval) the recordings the mcap_recorder node writes.',
    )
    sub = parser.add_subparsers(dest='bag_command', metavar='SUBCOMMAND', required=True)
    p = sub.add_parser(
        'info',
        help='topics, counts, duration, episodes and run metadata of a bag',
        description='Print a bag\'s topics, message counts, duration, episodes (from the '
        '/ludo/episode/result records) and run metadata, like `ros2 bag info`.',
    )
    # nargs='?': `--json RUN.mcap`, the spelling of when --json was a switch, still works
    p.add_argument('bag', metavar='RUN.mcap|BAG_DIR', nargs='?')
    add_json_or_stdout(p, 'the summary')
    p.set_defaults(func=run_info)
    r = sub.add_parser(
        'recover',
        help='rewrite the intact part of a killed recording as a complete file',
        description='Read BROKEN.mcap record by record, keep every intact chunk and metadata '
        'record up to where the file is cut, and write them to FIXED.mcap with a '
        'rebuilt summary and index.',
    )
    r.add_argument('broken', metavar='BROKEN.mcap')
    r.add_argument('fixed', metavar='FIXED.mcap')
    r.add_argument('--force', action='store_true', help='replace FIXED.mcap if it exists')
    r.set_defaults(func=run_recover)
    from ludo_bridge.bag_play import add_parser as add_play
    from ludo_bridge.eval_bag import add_parser as add_eval

    add_play(sub)
    add_eval(sub)


def run_info(args: argparse.Namespace) -> int:
    bag, out = args.bag, args.json
    if bag is None and out not in (None, STDOUT):
        bag, out = str(out), STDOUT  # `bag info --json RUN.mcap`: --json was a switch
    if bag is None:
        return fail('bag info', 'give the recording: ludo bag info RUN.mcap|BAG_DIR', EXIT_USAGE)
    try:
        info = bag_info(bag)
    except BagError as exc:
        return report_failure('info', exc)
    if out is None:
        print(format_info(info))
    elif out == STDOUT:
        print(json.dumps(info.to_json(), indent=2))
    else:
        try:
            Path(out).write_text(json.dumps(info.to_json(), indent=2) + '\n')
        except OSError as exc:
            return fail('bag info', f'--json {out}: cannot write ({exc.strerror or exc})')
        print(f'wrote {out}')
    return EXIT_OK


def run_recover(args: argparse.Namespace) -> int:
    try:
        report = recover(args.broken, args.fixed, overwrite=args.force)
    except BagError as exc:
        return report_failure('recover', exc)
    except OSError as exc:
        return report_failure(
            'recover', BagError(f'{args.fixed}: cannot write ({exc.strerror or exc})')
        )
    print(report.line())
    return 0
