"""The MCAP recorder core: ROS 2 messages to one crash-tolerant ``.mcap`` file, without rclpy.

What a file written here holds (the ``ros2`` MCAP profile, what rosbag2's MCAP plugin writes, so
Foxglove, the ``mcap`` tools and ``rosbags`` open it without conversion):

- one Schema per message type, encoding ``ros2msg``, named ``pkg/msg/Type``, whose data is the
  type's ``.msg`` text followed by every nested type's text after an 80-``=`` separator and a
  ``MSG: pkg/Type`` line (the "full concatenated definition" rosbag2 stores);
- one Channel per topic, message encoding ``cdr``, with the topic's offered QoS in rosbag2's
  ``offered_qos_profiles`` YAML and the LUDO QoS profile name;
- Message records holding the CDR bytes exactly as DDS delivered them (a raw subscription) or as
  ``rclpy.serialization.serialize_message`` made them;
- Metadata records: ``ludo.recorder`` (format version, start time, host, command) and one record
  per run-metadata section (``ludo.run.config``, ``ludo.run.checkpoints``, ...), see
  ``run_metadata``.

Crash tolerance: messages are grouped in small compressed chunks (``chunk_size`` bytes, and at
most ``flush_period_s`` old), and each finished chunk goes straight to the file descriptor (no
user-space buffer behind the chunk builder). A SIGKILL therefore loses at most the chunk being
built; ``ludo bag recover`` (``ludo_bridge.bag``) rebuilds the summary and index of the rest.
``close()`` writes the summary section (statistics, chunk/metadata indexes) and the footer.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import re
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ludo_msgs_py.packages import PACKAGES as LUDO_PACKAGES
from ludo_msgs_py.params import NodeParams, Param
from ludo_msgs_py.topics import TOPICS
from ludo_sim.files import file_sha256

RECORDER_FORMAT_VERSION = 1
"""Version of the LUDO bag layout (metadata names, channel metadata keys). Bump on a change that
readers must know about; ``ludo_bridge.bag`` says which versions it reads."""
PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
META_RECORDER = 'ludo.recorder'
META_RUN_PREFIX = 'ludo.run.'
DEFAULT_CHUNK_SIZE = 64 * 1024
DEFAULT_FLUSH_PERIOD_S = 1.0
DISCOVER_PREFIX = '/ludo/'

RECORDER_PARAMS = NodeParams(
    'mcap_recorder',
    (
        Param(
            'output',
            '',
            'the .mcap file to write, or a rosbag2 bag directory (any path not ending in .mcap: '
            'DIR/DIR_0.mcap + metadata.yaml); required, an existing one is refused',
        ),
        Param('overwrite', False, 'replace an existing output file'),
        Param(
            'topics',
            [t.name for t in TOPICS],
            'topic-table topics to record (ludo_msgs_py.topics.TOPICS)',
            in_yaml=False,
        ),
        Param('discover', True, f'also record other {DISCOVER_PREFIX}* topics seen in the graph'),
        Param(
            'metadata',
            '',
            'run metadata, a JSON object: config, checkpoints (role -> path), dataset_root, '
            'dataset_fingerprint, or other objects (one section each)',
        ),
        Param('compression', 'zstd', 'zstd | lz4 | none'),
        Param(
            'chunk_size',
            DEFAULT_CHUNK_SIZE,
            'bytes per chunk before it is written (a SIGKILL loses at most one)',
        ),
        Param(
            'flush_period',
            DEFAULT_FLUSH_PERIOD_S,
            'seconds after which a non-full chunk is written anyway',
        ),
    ),
)
"""Every parameter of the mcap_recorder node (``recorder_node``), its YAML and ``--help``."""
COMPRESSIONS = ('zstd', 'lz4', 'none')
SEPARATOR = '=' * 80

_BUILTIN_TYPES = frozenset(
    (
        'bool',
        'byte',
        'char',
        'float32',
        'float64',
        'int8',
        'uint8',
        'int16',
        'uint16',
        'int32',
        'uint32',
        'int64',
        'uint64',
        'string',
        'wstring',
    )
)
_TYPE_RE = re.compile(r'^([A-Za-z][A-Za-z0-9_]*)/(?:msg/)?([A-Z][A-Za-z0-9]*)$')


class BagError(Exception):
    """Root of the recorder's and the bag tools' errors; the message names the file."""


# --- message definitions ---------------------------------------------------------------------
def share_dirs() -> list[Path]:
    """Where installed interface packages keep ``share/<pkg>/msg/*.msg``: the ament prefixes,
    then the interpreter's prefix (the venv is the ROS prefix on this machine)."""
    dirs: list[Path] = []
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / 'share')
    dirs.append(Path(sys.prefix) / 'share')
    return list(dict.fromkeys(dirs))


def split_type(type_string: str) -> tuple[str, str]:
    """(package, Type) of 'pkg/msg/Type' or 'pkg/Type'; ValueError otherwise."""
    match = _TYPE_RE.match(str(type_string))
    if match is None:
        raise ValueError(f'message type {type_string!r} is not of the form pkg/msg/Type')
    return match.group(1), match.group(2)


def msg_file(type_string: str, search: Iterable[Path] | None = None) -> Path:
    """The installed ``.msg`` file of a message type; ValueError names the directories tried."""
    pkg, name = split_type(type_string)
    tried = []
    for share in search if search is not None else share_dirs():
        path = Path(share) / pkg / 'msg' / f'{name}.msg'
        if path.is_file():
            return path
        tried.append(str(path.parent))
    raise ValueError(
        f'message type {pkg}/msg/{name}: no {name}.msg in {", ".join(tried) or "no share dir"}'
    )


def _field_types(pkg: str, text: str) -> list[str]:
    """The complex (non-builtin) field types of a ``.msg`` text, as 'pkg/Type', in order."""
    out = []
    for raw in text.splitlines():
        line = raw.split('#', 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) < 2 or '=' in parts[1] or (len(parts) > 2 and parts[2].startswith('=')):
            continue  # a constant ("uint8 FOO=1" or "uint8 FOO = 1")
        base = re.sub(r'\[.*\]$', '', parts[0])  # arrays: T[], T[3], T[<=3]
        base = re.sub(r'<=\d+$', '', base)  # bounded strings: string<=10
        if base in _BUILTIN_TYPES:
            continue
        if base == 'Header':
            base = 'std_msgs/Header'  # the one unqualified name ROS keeps from ROS 1
        out.append(base if '/' in base else f'{pkg}/{base}')
    return out


def message_definition(type_string: str, search: Iterable[Path] | None = None) -> str:
    """Full concatenated ``ros2msg`` definition of a type (its text, then each nested type once).

    The layout is rosbag2's: nested definitions follow in depth-first order, each after a line of
    80 '=' and a 'MSG: pkg/Type' line.
    """
    search = list(search) if search is not None else share_dirs()
    pkg, name = split_type(type_string)
    top = msg_file(type_string, search).read_text(encoding='utf-8')
    seen = {f'{pkg}/{name}'}
    parts: list[str] = []

    def visit(owner_pkg: str, text: str) -> None:
        for dep in _field_types(owner_pkg, text):
            dep_pkg, dep_name = split_type(dep)
            key = f'{dep_pkg}/{dep_name}'
            if key in seen:
                continue
            seen.add(key)
            dep_text = msg_file(key, search).read_text(encoding='utf-8')
            parts.append(f'{SEPARATOR}\nMSG: {key}\n{dep_text.rstrip()}\n')
            visit(dep_pkg, dep_text)

    visit(pkg, top)
    return ''.join([top.rstrip() + '\n', *parts])


def normalise_type(type_string: str) -> str:
    pkg, name = split_type(type_string)
    return f'{pkg}/msg/{name}'


# --- QoS as rosbag2 writes it ----------------------------------------------------------------
def offered_qos_yaml(reliability: str, durability: str, depth: int) -> str:
    """rosbag2's ``offered_qos_profiles`` channel text for one publisher profile (Jazzy layout:
    the YAML of the list ``ludo_bridge.rosbag2.qos_profile`` spells)."""
    from ludo_bridge.rosbag2 import dump_yaml, qos_profile

    return dump_yaml([qos_profile(reliability, durability, depth)])


# --- run metadata ----------------------------------------------------------------------------
def dataset_fingerprint(root: str | Path) -> str:
    """sha1 of every file's relative path and size under ``root`` (cheap: stats, no reads).

    Two dataset roots with the same fingerprint hold the same files at the same sizes; a
    regenerated or edited world almost surely differs.
    """
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f'dataset root {root}: not a directory')
    digest = hashlib.sha1()
    entries = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        for name in filenames:
            full = Path(dirpath) / name
            try:
                size = full.stat().st_size
            except OSError:
                continue
            entries.append(f'{full.relative_to(root).as_posix()}\0{size}')
    for entry in sorted(entries):
        digest.update(entry.encode('utf-8', 'surrogateescape') + b'\n')
    return f'sha1:{digest.hexdigest()}:{len(entries)}files'


def git_commit(where: str | Path | None = None) -> str | None:
    """HEAD commit of the repository holding ``where`` (this file by default), '+dirty' if so."""
    cwd = Path(where) if where is not None else Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ['git', 'rev-parse', 'HEAD'],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ['git', 'status', '--porcelain', '--untracked-files=no'],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ('+dirty' if dirty else '') if head else None


_VERSION_PACKAGES = (
    *LUDO_PACKAGES,
    'mcap',
    'mcap-ros2-support',
    'rosbags',
    'numpy',
    'torch',
    'pymavlink',
)


def package_versions(names: Iterable[str] = _VERSION_PACKAGES) -> dict[str, str]:
    """Installed distribution versions (missing ones are left out), plus Python and rclpy's ROS."""
    from importlib.metadata import PackageNotFoundError, version

    out = {'python': platform.python_version()}
    for name in names:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            continue
    out['ros_distro'] = os.environ.get('ROS_DISTRO', 'jazzy')
    return out


def run_metadata(
    config: Mapping[str, Any] | None = None,
    checkpoints: Mapping[str, str | Path] | None = None,
    dataset_root: str | Path | None = None,
    dataset_fingerprint_value: str | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, dict[str, str]]:
    """The run-metadata sections a recorded run carries, as MCAP metadata (name -> str map).

    ``config`` is the run's configuration (written as JSON under ``ludo.run.config``);
    ``checkpoints`` maps a role ('classifier', 'policy') to a file whose sha256 is recorded; the
    dataset root is recorded with its fingerprint (computed unless given); git commit and package
    versions are always added.
    """
    sections: dict[str, dict[str, str]] = {}
    if config is not None:
        sections[META_RUN_PREFIX + 'config'] = {
            'json': json.dumps(dict(config), sort_keys=True, default=str)
        }
    if checkpoints:
        cks: dict[str, str] = {}
        for role, path in checkpoints.items():
            p = Path(path)
            cks[f'{role}.path'] = str(p)
            cks[f'{role}.sha256'] = file_sha256(p) if p.is_file() else 'missing'
        sections[META_RUN_PREFIX + 'checkpoints'] = cks
    if dataset_root is not None:
        fp = dataset_fingerprint_value or (
            dataset_fingerprint(dataset_root) if Path(dataset_root).is_dir() else 'missing'
        )
        sections[META_RUN_PREFIX + 'dataset'] = {'root': str(dataset_root), 'fingerprint': fp}
    commit = git_commit()
    sections[META_RUN_PREFIX + 'git'] = {'commit': commit or 'unknown'}
    sections[META_RUN_PREFIX + 'versions'] = package_versions()
    for name, values in (extra or {}).items():
        sections[META_RUN_PREFIX + name] = {
            str(k): v if isinstance(v, str) else json.dumps(v, default=str)
            for k, v in dict(values).items()
        }
    return sections


def metadata_from_json(text: str) -> dict[str, dict[str, str]]:
    """Run-metadata sections from the recorder node's ``metadata`` parameter (a JSON object).

    Recognised keys: ``config`` (object), ``checkpoints`` (role -> path), ``dataset_root``,
    ``dataset_fingerprint``; any other key whose value is an object becomes its own section.
    """
    if not text.strip():
        return run_metadata()
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f'metadata: not valid JSON ({exc})') from None
    if not isinstance(data, dict):
        raise ValueError(f'metadata: expected a JSON object, got {type(data).__name__}')
    known = {'config', 'checkpoints', 'dataset_root', 'dataset_fingerprint'}
    extra = {k: v for k, v in data.items() if k not in known}
    bad = [k for k, v in extra.items() if not isinstance(v, dict)]
    if bad:
        raise ValueError(
            f'metadata.{bad[0]}: expected an object (one metadata section), '
            f'got {type(extra[bad[0]]).__name__}'
        )
    if 'config' in data and not isinstance(data['config'], dict):
        raise ValueError('metadata.config: expected an object')
    if 'checkpoints' in data and not isinstance(data['checkpoints'], dict):
        raise ValueError('metadata.checkpoints: expected an object role -> path')
    return run_metadata(
        data.get('config'),
        data.get('checkpoints'),
        data.get('dataset_root'),
        data.get('dataset_fingerprint'),
        extra,
    )


# --- the writer ------------------------------------------------------------------------------
class _DirectSink:
    """A write-only file without a user-space buffer: every ``write`` reaches the kernel.

    mcap's Writer wraps a RawIOBase in a BufferedWriter; this object is not one, so what the
    Writer hands over (a finished chunk, its message index, a metadata record) is in the page
    cache at once and survives a SIGKILL of the process.
    """

    def __init__(self, path: Path, overwrite: bool) -> None:
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        self._fd = os.open(path, flags, 0o644)
        self._pos = 0

    def write(self, data: bytes | memoryview) -> int:
        view = memoryview(data)
        while view.nbytes:
            written = os.write(self._fd, view)
            view = view[written:]
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing is buffered here (the Writer calls it)."""

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass
class ChannelStats:
    topic: str
    msg_type: str
    channel_id: int
    messages: int = 0
    bytes: int = 0
    offered_qos: tuple[dict[str, Any], ...] = ()
    type_hash: str = ''


class McapRecorder:
    """Writes CDR messages of any ROS 2 types to one MCAP file (see the module docstring).

    ``add_topic`` before writing a topic's messages; ``write`` takes CDR bytes (a raw
    subscription's), ``write_message`` a message object (serialised with rclpy). ``close``
    finishes the file; without it the file is still readable up to the last finished chunk.
    """

    def __init__(
        self,
        path: str | Path,
        compression: str = 'zstd',
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_period_s: float = DEFAULT_FLUSH_PERIOD_S,
        overwrite: bool = False,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
        definitions_search: Iterable[Path] | None = None,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        if compression not in COMPRESSIONS:
            raise ValueError(
                f'compression {compression!r}: must be one of {", ".join(COMPRESSIONS)}'
            )
        if int(chunk_size) < 1:
            raise ValueError(f'chunk_size {chunk_size}: must be >= 1 byte')
        if float(flush_period_s) < 0:
            raise ValueError(f'flush_period_s {flush_period_s}: must be >= 0 (0 = size only)')
        self._open_output(Path(path), overwrite)
        kind = {
            'zstd': CompressionType.ZSTD,
            'lz4': CompressionType.LZ4,
            'none': CompressionType.NONE,
        }
        self.compression = compression
        self.chunk_size = int(chunk_size)
        self.flush_period_s = float(flush_period_s)
        self._writer = Writer(
            self._sink, chunk_size=self.chunk_size, compression=kind[compression], enable_crcs=True
        )
        self._writer.start(profile=PROFILE, library=self._library())
        self._search = list(definitions_search) if definitions_search is not None else share_dirs()
        self._schemas: dict[str, int] = {}
        self.channels: dict[str, ChannelStats] = {}
        self._sequence: dict[int, int] = {}
        self._pending_since: float | None = None
        self.started_ns = time.time_ns()
        self.first_log_ns: int | None = None
        self.last_log_ns: int | None = None
        self.closed = False
        self._writer.add_metadata(
            META_RECORDER,
            {
                'format_version': str(RECORDER_FORMAT_VERSION),
                'started_ns': str(self.started_ns),
                'host': platform.node(),
                'pid': str(os.getpid()),
                'command': ' '.join(sys.argv),
                'compression': compression,
                'chunk_size': str(self.chunk_size),
            },
        )
        for name, values in (metadata or {}).items():
            self.add_metadata(name, values)

    def _open_output(self, path: Path, overwrite: bool) -> None:
        """``self.path`` (and ``self.bag_dir`` for a bag directory) and the open file sink;
        BagError for an output that exists or cannot be created."""
        from ludo_bridge.rosbag2 import is_bag_directory_path, storage_file

        self.bag_dir: Path | None = None
        self.path = path
        if is_bag_directory_path(self.path):
            # a rosbag2 bag directory, refused when it exists as rosbag2's writer refuses it
            if self.path.exists():
                raise BagError(
                    f'{self.path}: exists (a bag directory is never overwritten; remove it or '
                    f'record to a new one)'
                )
            try:
                self.path.mkdir(parents=True)
            except OSError as exc:
                raise BagError(f'{self.path}: cannot create ({exc.strerror})') from None
            self.bag_dir, self.path = self.path, storage_file(self.path)
        elif self.path.is_dir():
            raise BagError(f'{self.path}: is a directory, expected an .mcap file path')
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._sink = _DirectSink(self.path, overwrite)
        except FileExistsError:
            raise BagError(
                f'{self.path}: exists (refusing to overwrite a recording; '
                f'remove it or set overwrite)'
            ) from None
        except OSError as exc:
            raise BagError(f'{self.path}: cannot create ({exc.strerror})') from None

    @staticmethod
    def _library() -> str:
        from importlib.metadata import PackageNotFoundError, version

        try:
            mcap_version = version('mcap')
        except PackageNotFoundError:
            mcap_version = '?'
        return f'ludo_bridge.recorder/{RECORDER_FORMAT_VERSION} (python mcap {mcap_version})'

    # --- set-up ---
    def add_metadata(self, name: str, values: Mapping[str, str]) -> None:
        """One MCAP metadata record (written at once, outside the chunks)."""
        self._check_open()
        clean = {str(k): str(v) for k, v in values.items()}
        self._writer.add_metadata(str(name), clean)

    def add_topic(self, topic: str, msg_type: str, qos: Mapping[str, Any] | None = None) -> int:
        """Register a topic's channel (and its type's schema once); returns the channel id.

        ``qos`` has 'reliability', 'durability', 'depth' (and optionally 'profile', the LUDO QoS
        profile name): the publisher's offered profile, stored the way rosbag2 stores it.
        """
        self._check_open()
        if topic in self.channels:
            return self.channels[topic].channel_id
        full = normalise_type(msg_type)
        schema_id = self._schemas.get(full)
        if schema_id is None:
            text = message_definition(full, self._search)
            schema_id = self._writer.register_schema(full, SCHEMA_ENCODING, text.encode('utf-8'))
            self._schemas[full] = schema_id
        from ludo_bridge.rosbag2 import dump_yaml, qos_profile, type_description_hash

        offered: tuple[dict[str, Any], ...] = ()
        type_hash = type_description_hash(full, self._search)
        channel_meta: dict[str, str] = {}
        if qos:
            offered = (
                qos_profile(
                    qos.get('reliability', 'reliable'),
                    qos.get('durability', 'volatile'),
                    int(qos.get('depth', 10)),
                ),
            )
            channel_meta['offered_qos_profiles'] = dump_yaml(list(offered))
            if qos.get('profile'):
                channel_meta['ludo_qos'] = str(qos['profile'])
        channel_meta['topic_type_hash'] = type_hash  # as rosbag2's MCAP storage (Jazzy)
        channel_id = self._writer.register_channel(
            topic, MESSAGE_ENCODING, schema_id, channel_meta
        )
        self.channels[topic] = ChannelStats(topic, full, channel_id, 0, 0, offered, type_hash)
        self._sequence[channel_id] = 0
        return channel_id

    # --- writing ---
    def write(
        self,
        topic: str,
        data: bytes,
        log_time_ns: int | None = None,
        publish_time_ns: int | None = None,
    ) -> None:
        """Append one CDR-encoded message of a registered topic."""
        self._check_open()
        try:
            stats = self.channels[topic]
        except KeyError:
            raise BagError(
                f'{self.path}: topic {topic!r} not registered (add_topic first)'
            ) from None
        log_time = time.time_ns() if log_time_ns is None else int(log_time_ns)
        seq = self._sequence[stats.channel_id] = self._sequence[stats.channel_id] + 1
        self._writer.add_message(
            stats.channel_id,
            log_time,
            bytes(data),
            log_time if publish_time_ns is None else int(publish_time_ns),
            sequence=seq & 0xFFFFFFFF,
        )
        stats.messages += 1
        stats.bytes += len(data)
        if self.first_log_ns is None or log_time < self.first_log_ns:
            self.first_log_ns = log_time
        if self.last_log_ns is None or log_time > self.last_log_ns:
            self.last_log_ns = log_time
        now = time.monotonic()
        if self._pending_since is None:
            self._pending_since = now
        self.maybe_flush(now)

    def write_message(
        self,
        topic: str,
        msg: Any,
        log_time_ns: int | None = None,
        publish_time_ns: int | None = None,
    ) -> None:
        """Serialise a message object with rclpy (the same CDR as DDS) and append it."""
        from rclpy.serialization import serialize_message

        self.write(topic, serialize_message(msg), log_time_ns, publish_time_ns)

    def maybe_flush(self, now: float | None = None) -> bool:
        """Finish the chunk in progress if it is older than ``flush_period_s``; True if it did."""
        if self.closed or self._pending_since is None or self.flush_period_s <= 0:
            return False
        now = time.monotonic() if now is None else now
        if now - self._pending_since < self.flush_period_s:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Finish the chunk in progress (if any) and hand it to the kernel."""
        self._check_open()
        self._writer.flush()
        self._pending_since = None

    def bag_metadata(self) -> dict[str, Any]:
        """rosbag2's ``rosbag2_bagfile_information`` of what was recorded so far."""
        from ludo_bridge.rosbag2 import TopicRecord, bag_metadata

        topics = [
            TopicRecord(c.topic, c.msg_type, c.offered_qos, c.type_hash, c.messages)
            for c in self.channels.values()
        ]
        return bag_metadata(
            self.path.name,
            topics,
            self.first_log_ns or 0,
            self.last_log_ns or 0,
            {'ludo.recorder': self._library()},
        )

    def close(self, fsync: bool = True) -> None:
        """Write rosbag2's metadata (the ``rosbag2`` record, and ``metadata.yaml`` for a bag
        directory), the summary section (schemas, channels, statistics, indexes), the footer."""
        if self.closed:
            return
        from ludo_bridge.rosbag2 import dump_yaml, write_metadata

        info = self.bag_metadata()
        try:
            # what rosbag2's MCAP storage writes on close (update_metadata)
            self._writer.add_metadata('rosbag2', {'serialized_metadata': dump_yaml(info)})
            self._writer.finish()
            if fsync:
                self._sink.fsync()
        finally:
            self._sink.close()
            self.closed = True
        if self.bag_dir is not None:
            try:
                write_metadata(self.bag_dir, info)
            except OSError as exc:
                raise BagError(
                    f'{self.bag_dir}: cannot write metadata.yaml ({exc.strerror})'
                ) from None

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _check_open(self) -> None:
        if self.closed:
            raise BagError(f'{self.path}: recorder already closed')

    # --- figures ---
    @property
    def message_count(self) -> int:
        return sum(c.messages for c in self.channels.values())

    @property
    def bytes_written(self) -> int:
        return self._sink.tell()

    def counts(self) -> dict[str, int]:
        return {t: c.messages for t, c in self.channels.items()}
