"""rosbag2 bag directories: the layout, ``metadata.yaml`` and the QoS profiles, without rclpy.

``--record DIR`` (any path not ending in ``.mcap``) makes a bag directory the way rosbag2's
sequential writer does: ``DIR/`` is created (an existing one is refused), the messages go to
``DIR/<name of DIR>_0.mcap`` and, when the recording is closed, ``DIR/metadata.yaml`` describes
it. ``--record FILE.mcap`` keeps writing the bare file. The YAML follows the layout rosbag2 0.26
(ROS 2 Jazzy) writes, metadata version 9 (``rosbag2_storage/yaml.hpp``, ``qos.cpp``):

- ``storage_identifier: mcap``, ``relative_file_paths`` and ``files`` (path, starting time,
  duration, count) relative to the directory;
- ``starting_time`` / ``duration`` / ``message_count`` from the reception times (log times), as
  rosbag2 takes them from the received messages;
- ``topics_with_message_count``: name, type, ``cdr``, ``offered_qos_profiles`` as a list of
  profiles with policies spelled as strings (``keep_last``, ``reliable``, ...; the version-9
  form), and the REP-2011 ``type_description_hash`` from the type's installed ``.json``;
- ``compression_format`` / ``compression_mode`` empty (MCAP compresses its chunks itself, as
  rosbag2's MCAP storage does), ``custom_data`` and ``ros_distro``.

rosbag2 writes ``metadata.yaml`` only on close, so a killed recording is a directory without it:
the ``.mcap`` inside is then what ``ludo bag recover`` restores.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ludo_sim.files import atomic_write

METADATA_FILE = 'metadata.yaml'
METADATA_VERSION = 9  # rosbag2 0.26 (Jazzy): QoS policies as strings, a list per topic
STORAGE_ID = 'mcap'
MCAP_SUFFIX = '.mcap'
ROS_DISTRO = 'jazzy'  # the ROS 2 wheels this stack is built on
# RMW_DURATION_INFINITE, what Fast DDS reports for an unset deadline/lifespan/lease
DURATION_INFINITE = {'sec': 9223372036, 'nsec': 854775807}


class Rosbag2Error(ValueError):
    """A bag directory that cannot be read: the message names the directory and the field."""


def is_bag_directory_path(path: str | Path) -> bool:
    """``--record``'s rule: a path not ending in ``.mcap`` names a bag directory."""
    return not str(path).endswith(MCAP_SUFFIX)


def storage_file(bag_dir: str | Path) -> Path:
    """Where rosbag2 puts the first (here: only) storage file of a new bag directory."""
    d = Path(bag_dir)
    return d / f'{d.name}_0{MCAP_SUFFIX}'


def qos_profile(reliability: str, durability: str, depth: int) -> dict[str, Any]:
    """One offered QoS profile as rosbag2 (metadata version 9) serialises it."""
    return {
        'history': 'keep_last',
        'depth': int(depth),
        'reliability': reliability,
        'durability': durability,
        'deadline': dict(DURATION_INFINITE),
        'lifespan': dict(DURATION_INFINITE),
        'liveliness': 'automatic',
        'liveliness_lease_duration': dict(DURATION_INFINITE),
        'avoid_ros_namespace_conventions': False,
    }


def dump_yaml(data: Any) -> str:
    """YAML as rosbag2's files read (block style, keys in the order given)."""
    import yaml

    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False, allow_unicode=True)


def type_description_hash(msg_type: str, search: Iterable[Path]) -> str:
    """The REP-2011 hash (``RIHS01_...``) rosidl wrote into ``share/<pkg>/msg/<Type>.json``, or
    '' when no such file is installed (rosbag2 stores '' for an unknown hash too)."""
    pkg, _, name = msg_type.partition('/msg/')
    for share in search:
        path = Path(share) / pkg / 'msg' / f'{name}.json'
        if not path.is_file():
            continue
        try:
            hashes = json.loads(path.read_text(encoding='utf-8')).get('type_hashes', [])
        except (OSError, ValueError):
            return ''
        for entry in hashes:
            if entry.get('type_name') == msg_type:
                return str(entry.get('hash_string', ''))
    return ''


@dataclass(frozen=True)
class TopicRecord:
    """What metadata.yaml says of one topic."""

    name: str
    msg_type: str
    offered_qos: Sequence[Mapping[str, Any]]
    type_hash: str
    count: int


def bag_metadata(
    file_name: str,
    topics: Sequence[TopicRecord],
    start_ns: int,
    end_ns: int,
    custom_data: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a one-file bag."""
    count = sum(t.count for t in topics)
    start = start_ns if count else 0
    duration = max(0, end_ns - start_ns) if count else 0
    return {
        'version': METADATA_VERSION,
        'storage_identifier': STORAGE_ID,
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {
                'topic_metadata': {
                    'name': t.name,
                    'type': t.msg_type,
                    'serialization_format': 'cdr',
                    'offered_qos_profiles': [dict(q) for q in t.offered_qos],
                    'type_description_hash': t.type_hash,
                },
                'message_count': t.count,
            }
            for t in topics
        ],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [
            {
                'path': file_name,
                'starting_time': {'nanoseconds_since_epoch': start},
                'duration': {'nanoseconds': duration},
                'message_count': count,
            }
        ],
        'custom_data': dict(custom_data or {}),
        'ros_distro': os.environ.get('ROS_DISTRO') or ROS_DISTRO,
    }


def write_metadata(bag_dir: str | Path, info: Mapping[str, Any]) -> Path:
    """Write ``metadata.yaml`` (atomically: a reader never sees half of it)."""
    path = Path(bag_dir) / METADATA_FILE
    return atomic_write(path, dump_yaml({'rosbag2_bagfile_information': dict(info)}))


def read_metadata(bag_dir: str | Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` of a bag directory; Rosbag2Error names what is wrong
    (no metadata.yaml: the recording was not closed; not YAML; a missing field)."""
    import yaml

    d = Path(bag_dir)
    path = d / METADATA_FILE
    if not path.is_file():
        files = sorted(p.name for p in d.glob(f'*{MCAP_SUFFIX}'))
        hint = (
            f'; if its recorder was killed, restore {d / files[0]} with '
            f'`ludo bag recover {d / files[0]} FIXED.mcap`'
            if files
            else ''
        )
        raise Rosbag2Error(f'{d}: a directory without {METADATA_FILE}, not a bag{hint}')
    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
    except OSError as exc:
        raise Rosbag2Error(f'{path}: cannot read ({exc.strerror})') from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        what = getattr(exc, 'problem', None) or type(exc).__name__
        raise Rosbag2Error(f'{path}: not readable as YAML ({what}{where})') from None
    info = doc.get('rosbag2_bagfile_information') if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise Rosbag2Error(f'{path}: no rosbag2_bagfile_information mapping')
    return info


def bag_files(bag_dir: str | Path) -> list[Path]:
    """The storage files a bag directory's metadata.yaml lists, checked to exist."""
    d = Path(bag_dir)
    info = read_metadata(d)
    path = d / METADATA_FILE
    storage = info.get('storage_identifier')
    if storage != STORAGE_ID:
        raise Rosbag2Error(
            f'{path}: storage_identifier {storage!r}: only {STORAGE_ID!r} bags are read here'
        )
    names = info.get('relative_file_paths')
    if not isinstance(names, list) or not names:
        raise Rosbag2Error(f'{path}: relative_file_paths {names!r}: expected a list of files')
    files = [d / str(n) for n in names]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise Rosbag2Error(f'{path}: relative_file_paths: {", ".join(missing)} does not exist')
    return files
