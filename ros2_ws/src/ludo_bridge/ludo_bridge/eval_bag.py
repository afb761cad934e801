"""``ludo bag eval RUN.mcap``: a recorded run's metrics, recomputed from the bag alone.

The metrics are those of ``ludo policy eval``, computed by the same code: the bag's episodes
become a ``ludo_policy.evaluate.EvalResult`` whose ``summary()`` is printed with
``ludo_policy.cli.format_table`` and written with the same JSON layout (``{PART: summary,
"config": ...}``, plus a ``"bag"`` section with the checks). What comes from where:

- recognition, out-of-bounds and distance: the ``/ludo/episode/result`` records;
- the return (discounted, paper eq. 5): the run's ``/ludo/policy/decision`` records of each
  episode, rewarded by ``ludo_sim.aod.reward`` with the run's reward config (from the bag's
  ``ludo.run.config`` metadata, the paper's defaults otherwise) and discounted by
  ``ludo_sim.aod.reward.discounted``, exactly as the replay core does. The record itself only
  carries the undiscounted return;
- the checks that both sources agree, per episode: number of decisions = ``steps``; first
  decision's cell = ``start_cell``; the decisions' move ranges sum to ``distance``; their last
  cell is ``final_cell``; their rewards sum to the record's (undiscounted) ``return``; the
  perception result of the final observation (same stamp) gave ``predicted_label``; and every
  decision was taken on a recorded observation (an image with the decision's stamp).

Decisions are assigned to episodes in log-time order: a decision with ``step == 0`` opens the
next episode. Record schema versions: records are parsed strictly with this build's
``ludo_msgs_py.records``; a record written with another ``schema_version`` is upgraded when an
upgrade is known (``UPGRADES``), and otherwise the command stops and says which record, which
version, and why it cannot read it.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import struct
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ludo_bridge.bag_file import BagInputError, check_input, read_metadata, read_summary
from ludo_bridge.recorder import META_RECORDER, META_RUN_PREFIX, RECORDER_FORMAT_VERSION, BagError
from ludo_msgs_py.cli_types import EXIT_FAILURE, EXIT_USAGE, fail, json_file, policy_run

DEFAULT_PART = 'test'
RETURN_TOLERANCE = 1e-6
"""How far a recorded return may be from the one recomputed (in float64) from the decisions: the
vector env sums float32 rewards, which moves a return by ~1e-8; a wrong reward moves it >= 0.01."""

# (record name, schema_version) -> function turning that version's JSON object into the next
# version's. Version 1 is the first released version of every record, so nothing upgrades yet;
# a future schema change adds its upgrade here and a test with a bag of the old version.
UPGRADES: dict[tuple[str, int], Callable[[dict[str, Any]], dict[str, Any]]] = {}


class RecordVersionError(BagError):
    """A record in the bag has a schema version this build cannot read."""


def parse_versioned(record_cls: type, text: str, where: str) -> Any:
    """A record of ``record_cls`` from a bag's JSON
    text, upgrading old schema versions if known."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f'{record_cls.__name__}: not valid JSON ({exc})') from None
    name, current = record_cls.__name__, record_cls.SCHEMA_VERSION
    version = data.get('schema_version') if isinstance(data, dict) else None
    if isinstance(version, int) and not isinstance(version, bool) and version != current:
        if version > current:
            raise RecordVersionError(
                f'{where}: {name} schema_version {version} was written by a newer build '
                f'(this build reads up to {current}); evaluate it with that build'
            )
        while version < current:
            upgrade = UPGRADES.get((name, version))
            if upgrade is None:
                raise RecordVersionError(
                    f'{where}: {name} schema_version {version} is older than this build\'s '
                    f'{current} and no upgrade from version {version} is known '
                    f'(ludo_bridge.eval_bag.UPGRADES); version {min(current, 1)} '
                    'is the first version this project released'
                )
            data = upgrade(data)
            version = data.get('schema_version')
    return record_cls.from_dict(data)


def header_stamp_ns(cdr: bytes) -> int | None:
    """Header stamp of a stamped message straight from its CDR bytes (the header is field 1)."""
    if len(cdr) < 12 or cdr[0] != 0:
        return None
    endian = '<' if cdr[1] & 1 else '>'
    sec, nanosec = struct.unpack_from(f'{endian}iI', cdr, 4)
    return sec * 1_000_000_000 + nanosec


# --- reading the run -------------------------------------------------------------------------
@dataclass
class BagRun:
    """The records of one recorded run, in log-time order."""

    path: Path
    metadata: dict[str, dict[str, str]]
    episodes: list[Any]  # EpisodeResult
    decisions: list[Any]  # PolicyDecision
    classifications: dict[int, list[Any]]  # stamp -> ClassificationResult(s)
    image_stamps: set[int] | None  # None: images were not recorded
    config: dict[str, Any]
    config_source: str
    bad_records: list[str] = field(default_factory=list)
    duration_s: float = 0.0
    tracks: dict[int, str] = field(default_factory=dict)  # stamp -> TargetTrack status


def load_run(path: str | Path) -> BagRun:
    from ludo_msgs_py.records import (
        ClassificationResult,
        EpisodeResult,
        PolicyDecision,
        TargetTrack,
    )
    from ludo_msgs_py.topics import (
        CAMERA_IMAGE,
        DETECTION_TARGET,
        EPISODE_RESULT,
        PERCEPTION_RESULT,
        POLICY_DECISION,
    )

    p = check_input(path)
    with open(p, 'rb') as f:
        reader, _header, summary = read_summary(p, f)
        metadata = read_metadata(reader)
        recorder = metadata.get(META_RECORDER, {})
        fmt = recorder.get('format_version')
        if fmt is not None and (not fmt.isdigit() or int(fmt) > RECORDER_FORMAT_VERSION):
            raise BagError(
                f'{p}: written by recorder format {fmt}, this build reads up to '
                f'{RECORDER_FORMAT_VERSION}; use the newer build'
            )
        topics = {c.topic for c in summary.channels.values()}
        if EPISODE_RESULT.name not in topics:
            raise BagError(
                f'{p}: no {EPISODE_RESULT.name} channel: the bag holds no episode results '
                f'(recorded topics: {", ".join(sorted(topics)) or "none"})'
            )
        parsers = {
            EPISODE_RESULT.name: EpisodeResult,
            POLICY_DECISION.name: PolicyDecision,
            PERCEPTION_RESULT.name: ClassificationResult,
            DETECTION_TARGET.name: TargetTrack,
        }
        episodes, decisions, bad = [], [], []
        tracks: dict[int, str] = {}
        classifications: dict[int, list[Any]] = defaultdict(list)
        wanted = [t for t in parsers if t in topics]
        for _schema, channel, message, decoded in reader.iter_decoded_messages(
            topics=wanted, log_time_order=True
        ):
            where = f'{p}: {channel.topic} message at log time {message.log_time}'
            try:
                record = parse_versioned(parsers[channel.topic], decoded.data, where)
            except RecordVersionError:
                raise
            except ValueError as exc:
                bad.append(f'{channel.topic} @ {message.log_time}: {exc}')
                continue
            if channel.topic == EPISODE_RESULT.name:
                episodes.append(record)
            elif channel.topic == POLICY_DECISION.name:
                decisions.append(record)
            elif channel.topic == DETECTION_TARGET.name:
                tracks[record.stamp_ns] = record.status
            else:
                classifications[record.stamp_ns].append(record)
        image_stamps = _image_stamps(reader) if CAMERA_IMAGE.name in topics else None
        stats = summary.statistics
        duration = max(0, stats.message_end_time - stats.message_start_time) / 1e9
    config, source = _run_config(p, metadata)
    return BagRun(
        p,
        metadata,
        episodes,
        decisions,
        dict(classifications),
        image_stamps,
        config,
        source,
        bad,
        duration,
        tracks,
    )


def target_lost(run: BagRun) -> dict[str, Any] | None:
    """``--boxes detector`` runs: how often the detection node had no detection at the target
    (``lost``), at the episodes' final views (the one classified for recognition) and over
    every frame. None when the bag has no ``/ludo/detection/target`` record."""
    if not run.tracks:
        return None
    finals = [run.tracks.get(ep.stamp_ns) for ep in run.episodes]
    seen = [f for f in finals if f is not None]
    return {
        'final_views': len(seen),
        'final_lost_share': sum(f == 'lost' for f in seen) / len(seen) if seen else float('nan'),
        'frames': len(run.tracks),
        'frames_lost_share': sum(v == 'lost' for v in run.tracks.values()) / len(run.tracks),
    }


def _image_stamps(reader: Any) -> set[int]:
    """The header stamps of every recorded image (the observations the replay published)."""
    from ludo_msgs_py.topics import CAMERA_IMAGE

    stamps = set()
    for _schema, _channel, message in reader.iter_messages(
        topics=[CAMERA_IMAGE.name], log_time_order=False
    ):
        stamp = header_stamp_ns(message.data)
        if stamp is not None:
            stamps.add(stamp)
    return stamps


def _run_config(path: Path, metadata: dict[str, Any]) -> tuple[dict[str, Any], str]:
    """(the run's config, where it came from): the ludo.run.config metadata, else none."""
    config_text = metadata.get(META_RUN_PREFIX + 'config', {}).get('json')
    if not config_text:
        return {}, 'paper defaults (the bag has no ludo.run.config metadata)'
    try:
        return json.loads(config_text), f'{META_RUN_PREFIX}config metadata'
    except json.JSONDecodeError as exc:
        raise BagError(
            f'{path}: {META_RUN_PREFIX}config metadata is not valid JSON ({exc})'
        ) from None


def reward_config(config: dict[str, Any]) -> Any:
    from ludo_sim.aod.reward import PAPER_REWARD, RewardConfig

    values = config.get('reward')
    if not isinstance(values, dict):
        return PAPER_REWARD
    try:
        return RewardConfig(
            **{k: float(values[k]) for k in ('d1', 'd2', 'c', 'gamma') if k in values}
        )
    except (TypeError, ValueError) as exc:
        raise BagError(f'run config reward {values!r}: {exc}') from None


# --- recomputing the metrics -----------------------------------------------------------------
@dataclass
class Evaluation:
    result: Any  # ludo_policy.evaluate.EvalResult
    rows: list[dict[str, Any]]
    checks: dict[str, Any]
    policy: str
    part: str


def _group_decisions(decisions: list[Any], episodes: list[Any]) -> tuple[list[list[Any]], int]:
    """Each episode's decisions, and how many decisions follow the last result (an unfinished one).

    When the result stamps increase (they are the final observations' stamps), episode k owns the
    decisions stamped in (stamp[k-1], stamp[k]]: a decision the recorder missed then shows up as
    a gap in that episode only. Otherwise decisions are cut into episodes in log-time order at
    each ``step == 0``.
    """
    stamps = [e.stamp_ns for e in episodes]
    if all(a < b for a, b in zip(stamps, stamps[1:])):
        groups: list[list[Any]] = [[] for _ in episodes]
        leftover = 0
        for d in decisions:
            k = bisect.bisect_left(stamps, d.stamp_ns)
            if k < len(groups):
                groups[k].append(d)
            else:
                leftover += 1
        return groups, leftover
    cut: list[list[Any]] = []
    for d in decisions:
        if d.step == 0 or not cut:
            cut.append([])
        cut[-1].append(d)
    leftover = sum(len(g) for g in cut[len(episodes) :])
    return cut[: len(episodes)] + [[] for _ in range(len(episodes) - len(cut))], leftover


def evaluate_run(run: BagRun) -> Evaluation:
    if not run.episodes:
        raise BagError(
            f'{run.path}: no valid {"/ludo/episode/result"} record'
            + (
                f' ({len(run.bad_records)} malformed: {run.bad_records[0]})'
                if run.bad_records
                else ''
            )
        )
    cfg = reward_config(run.config)
    groups, unfinished = (
        _group_decisions(run.decisions, run.episodes) if run.decisions else ([], 0)
    )
    problems: list[str] = []
    notes: list[str] = []
    missing_decisions = 0
    n = len(run.episodes)
    discounted = np.full(n, np.nan)
    undiscounted = np.zeros(n)
    t_max = max([e.steps for e in run.episodes] + [int(run.config.get('t_max', 1) or 1)])
    actions = np.full((n, t_max), -1, dtype=np.int64)
    rows = []
    checked = {'decisions': 0, 'perception': 0, 'observations': 0}
    for k, ep in enumerate(run.episodes):
        name = f'episode {ep.episode} ({ep.env_id}/{ep.target_id})'
        group = groups[k] if k < len(groups) and groups[k] else None
        undiscounted[k] = ep.episode_return
        missing = sorted(set(range(ep.steps)) - {d.step for d in group or []}) if groups else []
        if missing:
            missing_decisions += 1
            problems.append(
                f'{name}: the decisions of steps {missing} (of {ep.steps}) are not in the bag '
                f'(the recorder was not subscribed yet, or they were dropped)'
            )
            group = None
        if group is not None:
            checked['decisions'] += 1
            checked['observations'] += run.image_stamps is not None
            discounted[k] = _check_decisions(
                name, ep, group, cfg, run.image_stamps, actions[k], problems, notes
            )
        elif ep.steps == 1:
            discounted[k] = ep.episode_return  # one reward: gamma^0 R_0
        if ep.predicted_label is not None:
            seen = run.classifications.get(ep.stamp_ns)
            if seen:
                checked['perception'] += 1
                if all(c.label != ep.predicted_label for c in seen):
                    problems.append(
                        f'{name}: predicted_label {ep.predicted_label!r}, the perception result '
                        f'of the final observation says {seen[-1].label!r}'
                    )
        rows.append(_episode_row(ep, actions[k], discounted[k]))
    result = _eval_result(run.episodes, discounted, undiscounted, actions)
    have_returns = not np.isnan(discounted).any()
    policies = sorted({e.policy for e in run.episodes})
    checks = {
        'agree': not problems,
        'problems': problems,
        'notes': notes,
        'checked_episodes': checked,
        'unfinished_episodes': unfinished,
        'malformed_records': run.bad_records,
        'return_source': ('decisions' if groups else 'episode results (single-step episodes only)')
        if have_returns
        else (
            f'unavailable: the decisions of {missing_decisions} multi-step episodes are '
            f'not all in the bag'
            if groups
            else 'unavailable: /ludo/policy/decision not recorded for multi-step episodes'
        ),
        'reward_config_source': run.config_source
        if isinstance(run.config.get('reward'), dict) or not run.config
        else f'paper defaults ({run.config_source} has no reward section)',
    }
    part = str(run.config.get('part') or DEFAULT_PART)
    return Evaluation(result, rows, checks, ','.join(policies), part)


def _check_decisions(
    name: str,
    ep: Any,
    group: list[Any],
    cfg: Any,
    image_stamps: set[int] | None,
    actions_row: np.ndarray,
    problems: list[str],
    notes: list[str],
) -> float:
    """Recompute one episode from its decisions (its actions go into ``actions_row``), append
    where the result disagrees to ``problems`` (a differing policy name to ``notes``); returns
    the discounted return."""
    from ludo_msgs_py.actions import move_distance
    from ludo_sim.aod import reward as R

    rewards = []
    for i, d in enumerate(group):
        terminal = i == len(group) - 1
        rewards.append(
            float(
                R.reward(
                    int(terminal),
                    int(ep.recognised and terminal),
                    int(d.is_stop),
                    move_distance(d.action_type, d.action_range),
                    cfg,
                )
            )
        )
    discounted = R.discounted(rewards, cfg)
    for i, d in enumerate(group[: len(actions_row)]):
        actions_row[i] = d.flat_action
    last = group[-1]
    final = last.current_cell if (last.is_stop or ep.out_of_bounds) else last.target_cell
    facts = [
        ('steps', ep.steps, len(group)),
        ('step indices', list(range(len(group))), [d.step for d in group]),
        ('start_cell', ep.start_cell, group[0].current_cell),
        ('final_cell', ep.final_cell, final),
        (
            'distance',
            ep.distance,
            sum(move_distance(d.action_type, d.action_range) for d in group),
        ),
    ]
    # a label, not a number: reported, does not fail the check
    if ep.policy != group[0].policy:
        notes.append(
            f'{name}: the result names the policy {ep.policy!r}, its decisions {group[0].policy!r}'
        )
    for what, recorded, recomputed in facts:
        if recorded != recomputed:
            problems.append(
                f'{name}: {what} {recorded} in the result, {recomputed} from its decisions'
            )
    if not math.isclose(ep.episode_return, sum(rewards), rel_tol=0, abs_tol=RETURN_TOLERANCE):
        hint = (
            ' (the record holds the discounted return, not the undiscounted one)'
            if math.isclose(ep.episode_return, discounted, abs_tol=RETURN_TOLERANCE)
            else ''
        )
        problems.append(
            f'{name}: return {ep.episode_return!r} in the result, {sum(rewards)!r} from '
            f'its decisions{hint}'
        )
    if ep.out_of_bounds and last.is_stop:
        problems.append(f'{name}: out_of_bounds but its last decision is a stop')
    if image_stamps is not None:
        missing = [d.stamp_ns for d in group if d.stamp_ns not in image_stamps]
        if missing:
            problems.append(f'{name}: decisions at stamps {missing[:3]} have no recorded image')
    return discounted


def _episode_row(ep: Any, actions_row: np.ndarray, discounted: float) -> dict[str, Any]:
    """One episode's record row (``ludo policy eval --records`` style)."""
    return {
        'episode': ep.episode,
        'env': f'{ep.env_id}/{ep.target_id}',
        'env_id': ep.env_id,
        'target_id': ep.target_id,
        'start_cell': list(ep.start_cell),
        'final_cell': list(ep.final_cell),
        'actions': [int(a) for a in actions_row if a >= 0],
        'recognised': ep.recognised,
        'out_of_bounds': ep.out_of_bounds,
        'return': None if math.isnan(discounted) else float(discounted),
        'undiscounted_return': float(ep.episode_return),
        'distance': ep.distance,
        'label': ep.label,
        'predicted_label': ep.predicted_label,
        'policy': ep.policy,
    }


def _eval_result(
    episodes: list[Any], discounted: np.ndarray, undiscounted: np.ndarray, actions: np.ndarray
) -> Any:
    """The ``EvalResult`` of the recorded episodes (records only when every return is known)."""
    from ludo_policy.evaluate import EpisodeRecords, EvalResult

    n = len(episodes)
    oob = np.array([e.out_of_bounds for e in episodes], dtype=bool)
    reco = np.array([e.recognised for e in episodes], dtype=bool)
    dist = np.array([e.distance for e in episodes], dtype=np.int64)
    counted = ~oob
    have_returns = not np.isnan(discounted).any()
    env_names = sorted({f'{e.env_id}/{e.target_id}' for e in episodes})
    env_index = np.array(
        [env_names.index(f'{e.env_id}/{e.target_id}') for e in episodes], dtype=np.int64
    )
    # views need the dataset's tables; cells are in the rows
    unknown_view = np.full(n, -1, dtype=np.int64)
    records = (
        EpisodeRecords(
            env_index=env_index,
            start_view=unknown_view,
            final_view=unknown_view.copy(),
            actions=actions,
            recognised=reco,
            out_of_bounds=oob,
            returns=discounted,
            undiscounted=undiscounted,
            distance=dist,
        )
        if have_returns
        else None
    )
    result = EvalResult(
        episodes=n,
        counted=int(counted.sum()),
        out_of_bounds=int(oob.sum()),
        returns=discounted[counted] if have_returns else np.zeros(0),
        undiscounted=undiscounted[counted],
        recognised=reco[counted],
        distance=dist[counted],
        records=records,
    )
    return result


def results_json(
    run: BagRun, ev: Evaluation, with_records: bool, seconds: float
) -> dict[str, Any]:
    """The ``ludo policy eval`` JSON layout: {PART: summary, 'config': ..., 'bag': ...}."""
    summary = ev.result.summary()
    if with_records:
        summary['records'] = ev.rows
    summary['environments'] = len({r['env'] for r in ev.rows})
    summary['seconds'] = round(seconds, 3)
    config = {
        **run.config,
        'method': ev.policy,
        'episodes': len(ev.rows),
        'return': 'discounted (paper eq. 5)',
        'source': f'ludo eval-bag {run.path}',
    }
    if 'episodes' in run.config and run.config['episodes'] != len(ev.rows):
        config['episodes_planned'] = run.config['episodes']
    bag = {
        'path': str(run.path),
        'duration_s': run.duration_s,
        'checks': ev.checks,
        'metadata': {k: v for k, v in run.metadata.items() if k.startswith(META_RUN_PREFIX)},
    }
    return {ev.part: summary, 'config': config, 'bag': bag}


# --- replay through another policy ----------------------------------------------------------
def env_config_of(config: dict[str, Any]) -> Any:
    """The run's ``EnvConfig`` from its recorded config (defaults where a field is absent)."""
    from ludo_msgs_py.actions import DEFAULT_MAX_RANGE
    from ludo_sim.aod.core import EnvConfig

    try:
        return EnvConfig(
            t_max=int(config.get('t_max', 4)),
            max_range=int(config.get('max_range', DEFAULT_MAX_RANGE)),
            oob=str(config.get('oob', 'discard')),
            reward=reward_config(config),
        )
    except (TypeError, ValueError) as exc:
        raise BagError(f'run config {config!r}: {exc}') from None


def replay(
    run: BagRun,
    artifacts: str | Path,
    method: str | None = None,
    policy_dir: str | None = None,
    split: int | None = None,
    part: str | None = None,
) -> tuple[dict[str, Any], str, Any]:
    """The recorded episodes' start views rolled out in-process by another policy.

    The episodes are rebuilt with ``ludo_policy.evaluate.evaluate`` from the run's seed (episode k
    of seed s is ``episode_starts(...)[k]``, the schedule ``ludo run`` uses), and every recorded
    episode's environment and start cell must be that schedule's, or the replay is refused: it
    would compare different episodes. The classifier is the cache's: to replay through another
    classifier, point ``artifacts`` at a cache built with it.
    Returns (summary, name of the replayed policy,
    (tables, env indices, start views) of the schedule).
    """
    from ludo_policy.evaluate import evaluate
    from ludo_policy.methods import TRAIN_TUNED_NAMES, build_policy
    from ludo_policy.trained import load_run_policy
    from ludo_sim.aod.core import Dynamics
    from ludo_sim.aod.schedule import episode_starts, evaluation_seeds
    from ludo_sim.aod.tables import load_tables

    cfg = run.config
    if 'seed' not in cfg:
        raise BagError(
            f'{run.path}: the run config has no seed, so '
            'its start views cannot be rebuilt in-process'
        )
    split = int(split if split is not None else cfg.get('split', 1))
    part = str(part or cfg.get('part') or DEFAULT_PART)
    try:
        tables = load_tables(artifacts, split, part)
    except (FileNotFoundError, ValueError) as exc:
        raise BagError(
            f'cannot load the split {split} {part} tables from {artifacts}: {exc}'
        ) from None
    env_config = env_config_of(cfg)
    dynamics = Dynamics(tables, env_config)
    episodes = sorted(run.episodes, key=lambda e: e.episode)
    if [e.episode for e in episodes] != list(range(len(episodes))):
        raise BagError(
            f'{run.path}: episodes {[e.episode for e in episodes][:8]}... are not 0..N-1, '
            f'so they are not the seeded schedule of `ludo run`'
        )
    seed = int(cfg['seed'])
    envs, views = episode_starts(dynamics, len(episodes), evaluation_seeds(seed)[0])
    where = f'seed {seed} on the split {split} {part} tables in {artifacts}'
    _check_same_starts(run, episodes, tables, envs, views, where)
    try:
        if policy_dir:
            policy, extra = load_run_policy(policy_dir, tables)
            name = Path(policy_dir).name or str(policy_dir)
        else:
            # a method tuned on train environments is tuned there, as the policy node tunes it
            train = (
                {'train_tables': load_tables(artifacts, split, 'train')}
                if str(method) in TRAIN_TUNED_NAMES and part != 'train'
                else {}
            )
            policy, extra = build_policy(str(method), tables, env_config, **train, seed=seed)
            name = str(method)
        result = evaluate(
            policy,
            tables,
            env_config,
            episodes=len(episodes),
            seed=seed,
            cyclic=True,
            dynamics=dynamics,
        )
    except (ValueError, FileNotFoundError) as exc:
        raise BagError(f'replay through {policy_dir or method}: {exc}') from None
    summary = result.summary()
    summary.update(extra)
    summary['environments'] = tables.num_envs
    return summary, name, (tables, envs, views)


def _check_same_starts(
    run: BagRun, episodes: list[Any], tables: Any, envs: Any, views: Any, where: str
) -> None:
    """Every recorded episode started where the seeded schedule (``where``) starts it, or
    BagError: a replay would compare different episodes."""
    for ep, env, view in zip(episodes, envs, views):
        want = (f'{ep.env_id}/{ep.target_id}', tuple(ep.start_cell))
        have = (tables.env_names[int(env)], tuple(tables.grid.cell_of_index(int(view))))
        if want != have:
            raise BagError(
                f'{run.path}: episode {ep.episode} started at {want[0]} cell {list(want[1])}, but '
                f'{where} schedules {have[0]} cell {list(have[1])}: not the same episodes, '
                'refusing to compare'
            )


def by_start_occlusion_of(ev: Evaluation, schedule: Any) -> dict[str, Any] | None:
    """The recording's strict metrics by start-view occlusion (``ludo policy eval``'s breakdown),
    computable once the tables say how occluded each recorded start view was."""
    from ludo_policy.evaluate import by_start_occlusion

    records = ev.result.records
    if records is None:
        return None
    tables, envs, views = schedule
    # schedule is in episode order
    order = np.argsort([r['episode'] for r in ev.rows], kind='stable')
    strict = (records.recognised & ~records.out_of_bounds)[order]
    return by_start_occlusion(
        tables,
        np.asarray(envs),
        np.asarray(views),
        strict,
        records.returns[order],
        records.distance[order],
    )


# --- CLI -------------------------------------------------------------------------------------
def _target_lost_into(run: BagRun, summary: dict[str, Any]) -> str | None:
    """``target_lost`` into the part's summary; the line that says it (None: no tracks)."""
    lost = target_lost(run)
    if lost is None:
        return None
    summary['target_lost'] = lost
    return (
        f'target lost (no detection at it) at {lost["final_lost_share"]:.3f} of the '
        f'{lost["final_views"]} final views, {lost["frames_lost_share"]:.3f} of '
        f'{lost["frames"]} frames'
    )


def add_parser(bag_subparsers: argparse._SubParsersAction) -> None:
    """``ludo bag eval`` (``ludo eval-bag``, its old spelling, still runs:
    ``ludo_bringup.cli.OLD_COMMANDS``)."""
    p = bag_subparsers.add_parser(
        'eval',
        help='recompute a recorded run\'s metrics from its MCAP file',
        description='Recompute a recorded run\'s metrics (return, recognition rate, distance, the '
        'strict ones) from the episode results and decisions in its MCAP file, with the same '
        'maths and table as `ludo policy eval`, and check that results, decisions, perception '
        'results and observations agree. Exit 1 if they do not.',
    )
    p.add_argument('bag', metavar='RUN.mcap|BAG_DIR')
    p.add_argument(
        '--json',
        metavar='FILE',
        type=json_file,
        help='write the results here (the `ludo policy eval` JSON)',
    )
    p.add_argument('--records', action='store_true', help='add one record per episode to the JSON')
    replay_args = p.add_argument_group(
        'replay',
        'roll the recorded start views out in-process through another policy and print both side '
        'by side; the classifier is the cache\'s, so another classifier = --artifacts of a cache '
        'built with it',
    )
    who = replay_args.add_mutually_exclusive_group()
    who.add_argument(
        '--method',
        metavar='M',
        help='a heuristic or reference method (as `ludo policy eval --method`)',
    )
    who.add_argument(
        '--policy', type=policy_run, metavar='RUN/', help='a trained policy run directory'
    )
    replay_args.add_argument(
        '--artifacts', metavar='ART', help='artifacts directory holding the per-view cache'
    )
    replay_args.add_argument('--split', type=int, choices=(1, 2), help='default: the run\'s')
    replay_args.add_argument('--part', choices=('train', 'test'), help='default: the run\'s')
    p.set_defaults(func=run_eval_bag)


def _fail(exc: Exception) -> int:
    """One ``ludo bag eval: ...`` line; a bad input (BagInputError) is a usage error."""
    return fail('bag eval', exc, EXIT_USAGE if isinstance(exc, BagInputError) else EXIT_FAILURE)


def _print_checks(run: BagRun, checks: dict[str, Any], lost_line: str | None) -> None:
    """Where the numbers came from and whether the bag's records agree."""
    counted = checks['checked_episodes']
    print(
        f'return from {checks["return_source"]}; reward config from '
        f'{checks["reward_config_source"]}'
    )
    if lost_line:
        print(lost_line)
    if checks['unfinished_episodes']:
        print('the bag ends during an episode: its decisions have no result and are not counted')
    if run.bad_records:
        print(f'{len(run.bad_records)} malformed records skipped, first: {run.bad_records[0]}')
    for line in checks['notes'][:3]:
        print(
            f'note: {line}'
            + (f' (and {len(checks["notes"]) - 3} more)' if len(checks['notes']) > 3 else '')
        )
    if checks['agree']:
        print(
            f'check: results agree with the decisions ({counted["decisions"]} episodes), '
            f'perception results ({counted["perception"]}) '
            f'and observations ({counted["observations"]})'
        )
    else:
        print(
            f'check FAILED: {len(checks["problems"])} '
            'disagreements between results and recorded data:'
        )
        for line in checks['problems'][:10]:
            print(f'  {line}')


def run_eval_bag(args: argparse.Namespace) -> int:
    from ludo_policy.cli import format_table, write_json

    replaying = bool(args.method or args.policy)
    if replaying and not args.artifacts:
        return _fail(
            BagInputError('--method/--policy replay needs --artifacts ART (the per-view cache)')
        )
    if args.artifacts and not replaying:
        return _fail(BagInputError('--artifacts is only used with --method M or --policy RUN/'))
    started = time.perf_counter()
    try:
        run = load_run(args.bag)
        ev = evaluate_run(run)
    except BagError as exc:
        return _fail(exc)
    payload = results_json(run, ev, args.records, time.perf_counter() - started)
    lost_line = _target_lost_into(run, payload[ev.part])
    table = format_table(ev.policy, {ev.part: payload[ev.part]})
    if replaying:
        try:
            replayed, name, schedule = replay(
                run, args.artifacts, args.method, args.policy, args.split, args.part
            )
        except BagError as exc:
            return _fail(exc)
        breakdown = by_start_occlusion_of(ev, schedule)
        if breakdown is not None:
            payload[ev.part]['by_start_occlusion'] = breakdown
        payload['replay'] = {
            ev.part: replayed,
            'config': {
                'method': name,
                'artifacts': str(args.artifacts),
                'episodes': len(run.episodes),
                'seed': run.config.get('seed'),
            },
        }
        table += '\n' + format_table(name, {ev.part: replayed}).splitlines()[1]
    print(table)
    if replaying:
        print(
            f'row 1: the recording ({ev.policy}); row 2: its start views replayed in-process '
            f'through {payload["replay"]["config"]["method"]}'
        )
    checks = ev.checks
    _print_checks(run, checks, lost_line)
    if args.json:
        try:
            write_json(Path(args.json), payload)
        except OSError as exc:
            return _fail(BagError(f'cannot write {args.json}: {exc}'))
        print(f'wrote {args.json}')
    return 0 if checks['agree'] else 1
