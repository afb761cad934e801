"""One episode of a run record as the waypoints it flew.

``ludo run --json`` / ``ludo policy eval --json`` write per-episode rows (see
``ludo_policy.evaluate.EpisodeRecords.to_json``): ``env`` ('3-1-4/2'), ``start_cell``,
``final_cell``, ``actions`` (flat indices), ... This module finds row K in any of the shapes
those files take (a list of rows, ``{"records": [...]}`` or ``{"<part>": {"records": [...]}}``),
resolves the environment's geodetic origin (``origin.json`` of the subregion in the dataset, or
one given by hand) and turns the path into waypoints.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ludo_bridge.waypoint import BridgeError, Waypoint, WaypointPlanner, episode_cells
from ludo_sim.geodesy import GeoOrigin
from ludo_sim.grid import PAPER_GRID, Cell, GridSpec
from ludo_sim.layout import EnvId, subregion_dir

ORIGIN_FILE = 'origin.json'


class EpisodeError(BridgeError):
    """A run record, episode index or origin that cannot be used."""


@dataclass(frozen=True)
class EpisodePath:
    env: str
    episode: int
    cells: list[Cell]
    final_cell: Cell | None


def parse_episode_ref(text: str) -> tuple[Path, int]:
    """'RUN.json:K' -> (path, K)."""
    path, sep, k = str(text).rpartition(':')
    if not sep or not path or not k.isdigit():
        raise EpisodeError(
            f'--episode {text!r}: expected RUN.json:K with K an episode number >= 0'
        )
    return Path(path), int(k)


def _rows(doc: Any, source: str) -> list[dict[str, Any]]:
    if isinstance(doc, list):
        return doc
    if isinstance(doc, dict):
        if isinstance(doc.get('records'), list):
            return doc['records']
        parts = [
            v['records']
            for v in doc.values()
            if isinstance(v, dict) and isinstance(v.get('records'), list)
        ]
        if len(parts) == 1:
            return parts[0]
        if len(parts) > 1:
            holders = [k for k, v in doc.items() if isinstance(v, dict) and 'records' in v]
            raise EpisodeError(
                f'{source}: several parts hold records ({", ".join(holders)}); not yet selectable'
            )
    raise EpisodeError(
        f'{source}: no per-episode "records" list (write it with `ludo run --json`)'
    )


def load_episode(path: Path | str, k: int) -> dict[str, Any]:
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding='utf-8'))
    except FileNotFoundError:
        raise EpisodeError(f'{path}: no such file') from None
    except json.JSONDecodeError as exc:
        raise EpisodeError(f'{path}: not valid JSON ({exc})') from None
    rows = _rows(doc, str(path))
    by_number = {r.get('episode'): r for r in rows if isinstance(r, dict)}
    row = (
        by_number.get(k)
        if all('episode' in r for r in rows)
        else (rows[k] if k < len(rows) else None)
    )
    if row is None:
        raise EpisodeError(f'{path}: no episode {k} (the file has {len(rows)} episodes)')
    for key in ('env', 'start_cell', 'actions'):
        if key not in row:
            raise EpisodeError(f'{path}: episode {k} lacks {key!r}')
    return row


def load_episode_from_bag(path: Path | str, k: int) -> dict[str, Any]:
    """Episode K of a recorded run (MCAP) as a run-record row.

    Reads ``/ludo/episode/result`` and ``/ludo/policy/decision`` with the recorder's reader
    (``ludo_bridge.eval_bag.load_run``); decision sequences (a new one at step 0) pair with the
    episode results in log order, as ``ludo bag eval`` pairs them.
    """
    from ludo_bridge.eval_bag import load_run
    from ludo_bridge.recorder import BagError

    try:
        run = load_run(path)
    except BagError as exc:
        raise EpisodeError(str(exc)) from None
    groups: list[list[Any]] = []
    for d in run.decisions:
        if d.step == 0 or not groups:
            groups.append([])
        groups[-1].append(d)
    index = next((n for n, ep in enumerate(run.episodes) if ep.episode == k), None)
    if index is None:
        raise EpisodeError(
            f'{path}: no episode {k} (the bag has {len(run.episodes)} episode results)'
        )
    ep = run.episodes[index]
    if index >= len(groups):
        raise EpisodeError(f'{path}: episode {k} has no recorded /ludo/policy/decision messages')
    group = groups[index]
    if tuple(group[0].current_cell) != tuple(ep.start_cell):
        raise EpisodeError(
            f'{path}: episode {k}: first decision at {list(group[0].current_cell)} but the '
            f'episode started at {list(ep.start_cell)} (decisions missing from the bag?)'
        )
    return {
        'episode': k,
        'env': f'{ep.env_id}/{ep.target_id}',
        'start_cell': list(ep.start_cell),
        'final_cell': list(ep.final_cell),
        'actions': [d.flat_action for d in group],
        'max_range': group[0].max_range,
    }


def load_any(path: Path | str, k: int) -> dict[str, Any]:
    """Episode K of a ``ludo run --json`` record, or of a recorded run: a file ending in .mcap
    or a rosbag2 bag directory (``ludo run --record DIR``)."""
    if str(path).endswith('.mcap') or Path(path).is_dir():
        return load_episode_from_bag(path, k)
    return load_episode(path, k)


def episode_path(
    row: dict[str, Any], grid: GridSpec = PAPER_GRID, max_range: int = 4
) -> EpisodePath:
    max_range = int(row.get('max_range', max_range))
    cells = episode_cells(row['start_cell'], row['actions'], max_range, grid)
    final = tuple(row['final_cell']) if row.get('final_cell') is not None else None
    return EpisodePath(str(row['env']), int(row.get('episode', -1)), cells, final)  # type: ignore[arg-type]


def env_id_of(env: str) -> EnvId:
    """'3-1-4/2' (single-target env name) or '3-1-4' -> EnvId."""
    return EnvId.parse(str(env).split('/', 1)[0])


def parse_origin(text: str) -> GeoOrigin:
    parts = str(text).split(',')
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values):
        raise EpisodeError(f'origin {text!r}: expected LAT,LON[,ALT] in degrees / metres')
    return GeoOrigin(*values)


def dataset_origin(data_root: Path | str, env: str) -> GeoOrigin:
    """The subregion's origin from the dataset (``<region>/<r>-<s>/origin.json``)."""
    path = subregion_dir(Path(data_root), env_id_of(env)) / ORIGIN_FILE
    try:
        return GeoOrigin.from_dict(json.loads(path.read_text(encoding='utf-8')), str(path))
    except FileNotFoundError:
        raise EpisodeError(
            f'{path}: no origin.json for environment {env} in the dataset'
        ) from None
    except (ValueError, TypeError) as exc:
        raise EpisodeError(f'{path}: {exc}') from None


def episode_waypoints(path: EpisodePath, planner: WaypointPlanner) -> list[Waypoint]:
    return [planner.waypoint_of_cell(c) for c in path.cells]
