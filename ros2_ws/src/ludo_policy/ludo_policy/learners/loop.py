"""``train(config, train_tables, test_tables, out_dir)``:
one readable DQN loop for every learned method.

Top to bottom (CleanRL's ``dqn.py`` order): seeding, environment (``VectorAODEnv`` over the
cached train tables), networks (online f_theta + Q_phi, hard-updated target copy, optional
auxiliary world-model head), sequence replay, then the loop: act epsilon-greedily with the GRU
memory, store transitions, take gradient steps (TD loss of eq. 8, or per-branch TD targets
for MTL, plus zeta * auxiliary loss, eq. 10), copy the target every N_u episodes, and after
every epoch evaluate on train, val (train environments held out of fitting, ``val_fraction``)
and test environments with the shared evaluator, log curves (CSV, TensorBoard, PNG) and
checkpoint. ``resume=True`` continues from the last checkpoint
bit for bit (all RNG, environment, replay and optimiser state is in it).

Run directory: ``config.json``, ``manifest.json`` (cache fingerprints), ``curves.csv``,
``curves.png``, ``tb/`` (TensorBoard events), ``checkpoint.pt`` (resume state), ``policy.pt``
(the policy chosen on *train* environments: best val strict return over epochs, or best
train strict return without a hold-out) and
``last_policy.pt``.
"""

from __future__ import annotations

import copy
import csv
import json
import math
import time
from collections import Counter, deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from ludo_msgs_py.actions import num_actions
from ludo_policy.evaluate import evaluate
from ludo_policy.learners.agent import (
    POLICY_FILE,
    LearnedPolicy,
    build_network,
    obs_tensors,
    observation_config_of,
)
from ludo_policy.learners.aux_losses import AuxBatch, build_aux, build_occlusion_aux
from ludo_policy.learners.config import LearnerConfig, describe, env_config_of
from ludo_policy.learners.networks import DualBranchQ, earlier_same_label, with_extra_inputs
from ludo_policy.learners.replay import (
    Batch,
    SequenceReplay,
    SlotHistories,
    concat_batches,
    table_histories,
)
from ludo_policy.run_manifest import RUN_MANIFEST, cache_differences
from ludo_sim.aod.observation import ObservationConfig, Observer
from ludo_sim.aod.tables import ViewTables
from ludo_sim.aod.vector_env import VectorAODEnv
from ludo_sim.files import atomic_write

CHECKPOINT_FILE = 'checkpoint.pt'
CURVE_FIELDS = (
    'epoch',
    'episodes',
    'env_steps',
    'updates',
    'epsilon',
    'loss_rl',
    'loss_aux',
    'loss_occlusion',
    'train_episode_return',
    'seconds',
    'updates_per_s',
    'steps_per_s',
    'stop_bias',
)
EVAL_PARTS = ('train', 'val', 'test')  # val: held-out train environments (val_fraction > 0)
EVAL_FIELDS = (
    'return',
    'recognition_rate',
    'distance',
    'oob_share',
    'strict_recognition_rate',
    'strict_return',
)


class FeatureBank:
    """Per-view encoder inputs of one table set as torch tensors, gathered by (env, view) index."""

    def __init__(self, tables: ViewTables, thumbnails: np.ndarray | None = None):
        observer = Observer(tables, ObservationConfig(mode='geometry'), 1)
        self.bbox = torch.from_numpy(np.array(observer.bbox))
        self.azimuth = torch.from_numpy(np.array(observer.azimuth))
        self.confidence = torch.from_numpy(np.array(observer.confidence))
        self.predicted = torch.from_numpy(np.array(observer.predicted))
        # annotated occlusion levels: a training target only (occlusion_aux), never an input
        self.occlusion = torch.from_numpy(np.array(tables.occlusion)).long()
        self.features = {}
        for source, arr in (('raw', tables.features), ('purified', tables.features_purified)):
            if arr is not None:
                # into RAM (tables may be memory-mapped)
                self.features[source] = torch.from_numpy(np.array(arr))
        self.thumbnails = None if thumbnails is None else torch.from_numpy(np.array(thumbnails))

    def inputs(
        self,
        cfg: LearnerConfig,
        env: torch.Tensor,
        view: torch.Tensor,
        agree: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The encoder's feature columns of ``cfg`` at (env, view): image features, then the
        classifier's confidence and predicted class where the config observes them. With
        label_input, ``agree`` is each view's count of earlier views of its episode with the same
        label; None: (env, view) are histories [B, L] and it is counted along them."""
        label = self.predicted[env, view] if cfg.label_input else None
        if label is not None and agree is None:
            agree = earlier_same_label(label)
        return with_extra_inputs(
            self.get(cfg.feature_source, env, view),
            self.confidence[env, view] if cfg.confidence_input else None,
            label,
            agree,
        )

    def get(self, source: str, env: torch.Tensor, view: torch.Tensor) -> torch.Tensor:
        if source == 'thumbnail':
            if self.thumbnails is None:
                raise ValueError(
                    'predictive coding needs per-view thumbnails; build them with '
                    '`ludo cache build ... --thumbnails`'
                )
            return self.thumbnails[env, view].float() / 255.0
        if source not in self.features:
            raise ValueError(
                f'the tables have no {source!r} features (cache field '
                f'{"features" if source == "raw" else "features_purified"})'
            )
        return self.features[source][env, view].float()


@dataclass
class Losses:
    rl: float
    aux: float
    occlusion: float = float('nan')  # occlusion_aux's loss (nan: off)


class TableBackup:
    """The recursion's terms for every (env, view, action) of the fitted tables as tensors
    (``oracle.Backup``, the one place they are defined), for ``full_backup``: where each action
    leads, whether it stays in the data region, what it pays if it ends the episode or not."""

    def __init__(self, tables: ViewTables, cfg: LearnerConfig):
        from ludo_policy.oracle import Backup
        from ludo_sim.aod.core import Dynamics

        dynamics = Dynamics(tables, env_config_of(cfg))
        backup = Backup.of(dynamics)
        self.num_views = int(backup.dest.shape[0])
        self.dest = torch.from_numpy(backup.dest)  # [V, K]; V = off the grid
        self.can = torch.from_numpy(backup.can)  # [N, V, K]
        self.ends = torch.from_numpy(backup.ends)  # [N, V, K]
        self.final = torch.from_numpy(backup.final.astype(np.float32))  # [N, V, K]
        self.ongoing = torch.from_numpy(np.asarray(backup.ongoing, np.float32))  # [K]
        self.is_stop = torch.from_numpy(dynamics.action_is_stop)  # [K]


class Learner:
    """Networks, optimiser and the gradient step (the part of the loop that reads a batch)."""

    def __init__(self, cfg: LearnerConfig, feature_dim: int, backup: TableBackup | None = None):
        if cfg.full_backup and backup is None:
            raise ValueError('full_backup needs the fitted tables\' TableBackup')
        self.backup = backup
        self.cfg = cfg
        self.k = num_actions(cfg.max_range)
        self.online = build_network(cfg, feature_dim)
        self.target = copy.deepcopy(self.online).requires_grad_(False)
        self.aux = build_aux(cfg, feature_dim)
        self.occlusion = build_occlusion_aux(cfg)
        params = list(self.online.parameters())
        for head in (self.aux, self.occlusion):
            params += list(head.parameters()) if head is not None else []
        if cfg.weight_decay > 0:
            self.optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
        else:  # the paper's optimiser
            self.optimizer = torch.optim.Adam(params, lr=cfg.lr)
        self.params = params
        self.average: torch.nn.Module | None = None  # see acting_network

    def sync_target(self) -> None:
        self.target.load_state_dict(self.online.state_dict())

    def acting_network(self, epoch: int) -> torch.nn.Module:
        """The network a policy acts with at the end of ``epoch``: the online one, or with
        ``weight_average`` = N the running mean of its weights over the epoch ends from
        ``epochs - N + 1`` on (kept in ``self.average``, saved in the checkpoint)."""
        first = max(1, self.cfg.epochs - self.cfg.weight_average + 1)
        if not self.cfg.weight_average or epoch < first:
            return self.online
        if self.average is None or epoch == first:
            self.average = copy.deepcopy(self.online).requires_grad_(False)
            return self.average
        n = epoch - first + 1  # epoch ends in the mean, this one included
        with torch.no_grad():
            for mean, now in zip(
                self.average.state_dict().values(), self.online.state_dict().values()
            ):
                if mean.dtype.is_floating_point:
                    mean.mul_((n - 1) / n).add_(now, alpha=1.0 / n)
                else:
                    mean.copy_(now)
        return self.average

    def inputs(
        self, bank: FeatureBank, env: torch.Tensor, views: torch.Tensor, actions: torch.Tensor
    ):
        """Encoder inputs over the stored history: o_0..o_{T_max} with previous actions."""
        b, length = views.shape
        prev = torch.full((b, length), self.k, dtype=torch.int64)
        prev[:, 1:] = torch.where(actions >= 0, actions, self.k)
        e = env[:, None].expand(-1, length)
        feats = bank.inputs(self.cfg, e, views)
        return feats, bank.bbox[e, views], bank.azimuth[e, views], prev

    def full_backup_targets(
        self,
        bank: FeatureBank,
        env: torch.Tensor,
        views: torch.Tensor,
        t: torch.Tensor,
        states: torch.Tensor,
        t_states: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, ...]]:
        """Targets [B, K] of every action at the histories h_t (``full_backup``), the actions
        fitted [B, K] and (env, next view, lands) of every action for the world model.

        An action's target is the tables' terminal reward where it ends the episode (stop,
        leaving the data region, the last decision), else its step reward + gamma * the target
        network's value of h_t extended by (a, o'_a): its GRU stepped once from its state at h_t
        on the view a leads to (Double DQN: the online network picks a' there). States are the
        online and target encoders' states over the stored histories [B, L, H]."""
        cfg, fb, k = self.cfg, self.backup, self.k
        b = env.shape[0]
        rows = torch.arange(b)
        here = views[rows, t]
        dest = fb.dest[here]  # [B, K]
        ends = fb.ends[env, here] | (t + 1 >= cfg.t_max)[:, None]
        final = fb.final[env, here]
        stays = fb.can[env, here]  # [B, K] the action keeps the UAV in the data region
        e = env[:, None].expand(b, k)
        d = dest.clamp(max=fb.num_views - 1)  # off-grid entries end the episode (unused)
        with torch.no_grad():
            go = (~ends).reshape(-1).nonzero()[:, 0]  # the (row, action) pairs that go on
            eg, dg = e.reshape(-1)[go], d.reshape(-1)[go]
            agree = None
            if cfg.label_input:  # h_t's labels with the view the move lands on as step t + 1
                labels = bank.predicted[e[:, 0, None], views][go // k]  # [G, L]
                after = t[go // k] + 1
                labels[torch.arange(go.numel()), after] = bank.predicted[eg, dg]
                agree = earlier_same_label(labels, after)
            feats = bank.inputs(cfg, eg, dg, agree)
            step_in = (
                feats[:, None],
                bank.bbox[eg, dg][:, None],
                bank.azimuth[eg, dg][:, None],
                (go % k)[:, None],  # the move taken is the next step's previous action
            )
            next_mask = fb.can[eg, dg]  # [G, K] a' allowed at the next view

            def next_q(net: torch.nn.Module, h: torch.Tensor) -> torch.Tensor:
                hidden = h[go // k][None].contiguous()
                s_next, _ = net.encoder(*step_in, hidden)
                q = DualBranchQ.joint(*net.q(s_next[:, 0]))
                return q.masked_fill(~next_mask, -torch.inf)

            value = torch.zeros(b * k)
            if go.numel():
                q_target = next_q(self.target, t_states[rows, t])
                if cfg.double:
                    pick = next_q(self.online, states[rows, t].detach()).argmax(1, keepdim=True)
                    v = q_target.gather(1, pick)[:, 0]
                else:
                    v = q_target.max(1).values
                value[go] = torch.where(torch.isfinite(v), v, 0.0)
            y = torch.where(ends, final, fb.ongoing[None, :] + cfg.gamma * value.reshape(b, k))
        # with mask_moves, actions leaving the data region are never taken: left out, so the
        # additive dual-branch Q spends itself on the ones that are
        fit = stays if cfg.mask_moves else torch.ones_like(stays)
        lands = stays & ~fb.is_stop[None, :]
        return y, fit, (e, d, lands)

    @staticmethod
    def full_backup_loss(
        q_all: torch.Tensor, y: torch.Tensor, fit: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-row mean squared error over the fitted actions, and its root (the priority)."""
        w = fit.float()
        per_row = ((q_all - y).pow(2) * w).sum(1) / w.sum(1).clamp_min(1.0)
        return per_row, per_row.detach().sqrt()

    def update(self, batch: Batch, bank: FeatureBank) -> tuple[Losses, np.ndarray]:
        """One gradient step on a sampled batch; returns its losses and per-row TD errors.

        Over 80 lines: every switch of the learner (eq. 8-10, full backup, table histories) in
        the order it runs.
        """
        cfg = self.cfg
        env, views = torch.from_numpy(batch.env), torch.from_numpy(batch.views)
        actions, t = torch.from_numpy(batch.actions), torch.from_numpy(batch.t)
        reward = torch.from_numpy(batch.reward)
        # mixed Monte-Carlo weight per row: beta where the episode's return is known, else 0
        beta = cfg.mc_mix * torch.from_numpy(batch.ret_known).float()
        ret = torch.from_numpy(batch.ret)

        def mixed(y: torch.Tensor) -> torch.Tensor:
            return (1 - beta) * y + beta * ret

        not_done = torch.from_numpy(~batch.done).float()
        weight = torch.from_numpy(batch.weight)
        rows = torch.arange(t.shape[0])
        a = actions[rows, t]
        a_type, a_range = a // cfg.max_range, a % cfg.max_range
        feats, bbox, az, prev = self.inputs(bank, env, views, actions)
        with torch.no_grad():
            t_states, tq_type, tq_range, _ = self.target(feats, bbox, az, prev)
        if cfg.feature_dropout > 0:  # the online network only: targets stay clean
            d = self.online.encoder.feature_dim
            image = torch.nn.functional.dropout(feats[..., :d], cfg.feature_dropout, True)
            feats = torch.cat([image, feats[..., d:]], dim=-1)
        states, q_type, q_range, _ = self.online(feats, bbox, az, prev)
        qt, qr = q_type[rows, t], q_range[rows, t]
        if cfg.full_backup:
            y_all, fit, moves = self.full_backup_targets(bank, env, views, t, states, t_states)
            per_row, td = self.full_backup_loss(DualBranchQ.joint(qt, qr), y_all, fit)
            loss_rl = (weight * per_row).mean()
        else:  # eq. 8 on the sampled transitions
            # Double DQN: the online network picks a', the target network values it (per branch)
            if cfg.double:
                pick_type = q_type[rows, t + 1].argmax(-1, keepdim=True).detach()
                pick_range = q_range[rows, t + 1].argmax(-1, keepdim=True).detach()
                nxt_type = tq_type[rows, t + 1].gather(1, pick_type)[:, 0]
                nxt_range = tq_range[rows, t + 1].gather(1, pick_range)[:, 0]
            else:
                nxt_type, nxt_range = (
                    tq_type[rows, t + 1].max(-1).values,
                    tq_range[rows, t + 1].max(-1).values,
                )
            if cfg.td == 'joint':  # eq. 8 on the broadcast sum
                q_sa = qt.gather(1, a_type[:, None])[:, 0] + qr.gather(1, a_range[:, None])[:, 0]
                y = mixed(reward + cfg.gamma * not_done * (nxt_type + nxt_range))
                td = q_sa - y
                loss_rl = (weight * td.pow(2)).mean()
            else:  # MTL action branching: one TD target per branch
                td_type = qt.gather(1, a_type[:, None])[:, 0] - mixed(
                    reward + cfg.gamma * not_done * nxt_type
                )
                td_range = qr.gather(1, a_range[:, None])[:, 0] - mixed(
                    reward + cfg.gamma * not_done * nxt_range
                )
                loss_rl = (weight * (td_type.pow(2) + td_range.pow(2))).mean()
                td = 0.5 * (td_type.abs() + td_range.abs())
        loss_aux = loss_occlusion = torch.zeros(())
        if self.aux is not None or self.occlusion is not None:
            next_views = views[rows, t + 1]

            def next_target(source: str) -> torch.Tensor:
                return bank.get(source, env, next_views)

            def reencode(augment) -> torch.Tensor:
                return self.online.encoder(augment(feats), bbox, az, prev)[0]

            aux_batch = AuxBatch(
                states=states,
                target_states=t_states,
                t=t,
                action=a,
                reward=reward,
                has_next=not_done,
                next_target=next_target,
                reencode=reencode,
                next_occlusion=bank.occlusion[env, next_views],
            )
            if self.aux is not None and cfg.full_backup and cfg.aux == 'jepa':
                # l_psi learns where moves lead from aux_moves random landing moves per history
                e, d, lands = moves
                pick = torch.rand(lands.shape).masked_fill(~lands, -1.0)
                pick = pick.topk(min(cfg.aux_moves, self.k), dim=1).indices  # [B, M]
                loss_aux = self.aux.some_actions(
                    states[rows, t],
                    pick,
                    bank.get(cfg.aux_target, e.gather(1, pick), d.gather(1, pick)),
                    lands.gather(1, pick),
                )
            elif self.aux is not None:
                loss_aux = self.aux(aux_batch)
            if self.occlusion is not None:
                loss_occlusion = self.occlusion(aux_batch)
        loss = loss_rl + cfg.zeta * loss_aux
        if self.occlusion is not None:
            loss = loss + cfg.occlusion_aux * loss_occlusion
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.params, cfg.max_grad_norm)
        self.optimizer.step()
        losses = Losses(
            float(loss_rl.detach()),
            float(loss_aux.detach()),
            float(loss_occlusion.detach()) if self.occlusion is not None else float('nan'),
        )
        return losses, td.detach().numpy()


def epoch_summary(policy: Any, tables: ViewTables, cfg: LearnerConfig) -> dict[str, Any]:
    """The shared evaluator's summary of ``policy`` on ``tables`` as an epoch evaluates it:
    ``cfg.eval_episodes`` episodes, the fixed evaluation seed (never the training stream)."""
    return evaluate(
        policy,
        tables,
        env_config_of(cfg),
        episodes=cfg.eval_episodes,
        seed=cfg.seed + cfg.eval_seed_offset,
    ).summary()


def evaluate_parts(
    policy: Any,
    parts: dict[str, ViewTables | None],
    cfg: LearnerConfig,
    known: dict[str, dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """The epoch's ``{part}_{metric}`` curve entries: the shared evaluator on each part's tables
    (None: skipped), fixed evaluation seed, ``cfg.eval_episodes`` episodes; ``known``: parts
    whose ``epoch_summary`` of this policy was already computed (the stop-bias sweep's)."""
    entries: dict[str, Any] = {}
    for part, tables in parts.items():
        if tables is None:
            continue
        summary = (known or {}).get(part) or epoch_summary(policy, tables, cfg)
        entries.update({f'{part}_{key}': summary.get(key) for key in EVAL_FIELDS})
    return entries


def calibrate_stop_bias(
    policy: LearnedPolicy, val_tables: ViewTables | None, cfg: LearnerConfig
) -> tuple[float, dict[str, Any]]:
    """The stop bias of STOP_BIAS_GRID with the best strict return on the held-out train
    environments (ties: the smallest bias), set on ``policy``, and the held-out environments'
    ``epoch_summary`` with it. Test is never looked at."""
    from ludo_policy.learners.config import STOP_BIAS_GRID

    if val_tables is None:
        raise ValueError('calibrate_stop needs held-out environments (val_fraction > 0)')
    summaries: dict[float, dict[str, Any]] = {}
    for bias in STOP_BIAS_GRID:
        policy.stop_bias = float(bias)
        summaries[bias] = epoch_summary(policy, val_tables, cfg)
    best = max(STOP_BIAS_GRID, key=lambda x: (float(summaries[x]['strict_return']), -x))
    policy.stop_bias = float(best)
    return float(best), summaries[best]


def selection_part(has_val: bool) -> str:
    """The part whose strict return selects the policy file: the held-out train environments
    if there are any, else the fitted ones, never test. (Strict: out-of-bounds episodes count
    as the failures they are, so flying off the grid cannot look good.)"""
    return 'val' if has_val else 'train'


def selection_score(row: dict[str, Any], part: str) -> float:
    """A curves row's selection score on ``part`` (-inf when it has none)."""
    score = row.get(f'{part}_strict_return')
    return -math.inf if score is None else float(score)


def validation_split(
    num_envs: int,
    fraction: float,
    seed: int,
    fit_limit: int = 0,
    groups: list[str] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(fitted, held-out) environment indices, sorted: ``round(fraction * num_envs)`` (at least
    one when fraction > 0, at most num_envs - 1) held out by a seeded choice of its own, so the
    training stream's random numbers are the same with and without a hold-out. ``groups`` (one
    name per environment) holds out whole groups, taken in a seeded order until at least that
    many environments are out (never every group; with a single group, environments one by one
    as without ``groups``). ``fit_limit`` > 0 keeps only that many of
    the rest, taken in the same seeded order, so smaller fitted sets are subsets of larger ones."""
    n_val = 0 if fraction <= 0 else min(num_envs - 1, max(1, round(fraction * num_envs)))
    order = np.random.default_rng([seed, 0x5A11D]).permutation(num_envs)
    size = Counter(groups or ())
    names = sorted(size)
    if len(names) >= 2 and n_val:  # one group (a tiny world's single trial): env by env
        picked: set[str] = set()
        for g in np.random.default_rng([seed, 0x6A0]).permutation(len(names)):
            if sum(size[name] for name in picked) >= n_val or len(picked) == len(names) - 1:
                break
            picked.add(names[g])
        held = np.array([groups[i] in picked for i in order])
        order = np.concatenate([order[held], order[~held]])
        n_val = int(held.sum())
    fit = order[n_val:] if fit_limit <= 0 else order[n_val : n_val + fit_limit]
    return np.sort(fit), np.sort(order[:n_val])


def scene_of(env_name: str) -> str:
    """The scene an environment's target sits in: its name before '/' ("3-1-4/2" -> "3-1-4");
    every target of a trial shares its views' scenery and occluders."""
    return env_name.split('/', 1)[0]


def environment_split(
    cfg: LearnerConfig, train_tables: ViewTables
) -> tuple[ViewTables, ViewTables | None, np.ndarray, np.ndarray]:
    """The train environments a run fits on and those it holds out to select its policy
    (``val_fraction``, ``fit_envs``): (fit tables, val tables or None, fit idx, val idx)."""
    groups = [scene_of(name) for name in train_tables.env_names] if cfg.val_by == 'scene' else None
    fit_idx, val_idx = validation_split(
        train_tables.num_envs, cfg.val_fraction, cfg.seed, cfg.fit_envs, groups
    )
    whole = fit_idx.size == train_tables.num_envs
    fit_tables = train_tables if whole else train_tables.subset(fit_idx)
    val_tables = train_tables.subset(val_idx) if val_idx.size else None
    return fit_tables, val_tables, fit_idx, val_idx


def stop_counterfactuals(
    dynamics: Any, envs: np.ndarray, views: np.ndarray, actions: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, ...]:
    """Replay rows (env, views, actions, t, reward, done) of "stop instead" for the slots whose
    action a_t was a move: the same history h_t, a_t replaced by stop (range 1), the UAV stays at
    v_t, the episode ends rewarded by the classifier's answer at v_t (eq. 3: +-D1, no move cost).
    """
    from ludo_msgs_py.actions import ActionType, to_flat
    from ludo_sim.aod.reward import terminal_reward

    cfg = dynamics.config
    rows = np.flatnonzero(~dynamics.action_is_stop[actions[np.arange(len(t)), t]])
    tt, env = t[rows], envs[rows]
    here = views[rows, tt]
    cf_views = np.where(
        np.arange(views.shape[1])[None, :] > tt[:, None], here[:, None], views[rows]
    )
    cf_actions = actions[rows].copy()
    cf_actions[np.arange(rows.size), tt] = to_flat(ActionType.STOP, 1, cfg.max_range)
    recognised = dynamics.recognisable[env, here]
    reward = terminal_reward(recognised.astype(np.float32), 1, 0, cfg.reward).astype(np.float32)
    return env, cf_views, cf_actions, tt, reward, np.ones(rows.size, dtype=bool)


def epsilon_at(cfg: LearnerConfig, episodes: int) -> float:
    """Exponential decay from eps_start to the eps_end floor over training episodes."""
    return cfg.eps_end + (cfg.eps_start - cfg.eps_end) * math.exp(
        -episodes / cfg.eps_decay_episodes
    )


def _fingerprint(tables: ViewTables) -> dict[str, Any] | None:
    return (tables.meta or {}).get('fingerprint')


def _check_same_cache(out: Path, train_tables: ViewTables) -> None:
    """--resume only on the cache the run started on: other predictions or features would
    silently change the rewards and inputs mid-run."""
    differ = cache_differences(out, _fingerprint(train_tables))
    if differ:
        raise ValueError(
            f'{out}: --resume on another cache than the run was trained on (the cache differs '
            f'from its {RUN_MANIFEST} in {", ".join(differ)}); train into a new --out'
        )


def _rng_state(rng: np.random.Generator) -> str:
    return json.dumps(rng.bit_generator.state)


def _set_rng_state(rng: np.random.Generator, text: str) -> None:
    rng.bit_generator.state = json.loads(text)


def _np_to_torch(state: dict[str, Any]) -> dict[str, Any]:
    return {
        k: torch.from_numpy(np.ascontiguousarray(v)) if isinstance(v, np.ndarray) else v
        for k, v in state.items()
    }


def _torch_to_np(state: dict[str, Any]) -> dict[str, Any]:
    return {k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in state.items()}


def train(
    cfg: LearnerConfig,
    train_tables: ViewTables,
    test_tables: ViewTables | None,
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    stop_after_epochs: int | None = None,
    thumbnails: np.ndarray | None = None,
    log=print,
) -> Path:
    """Train ``cfg`` on ``train_tables``;
    evaluate on both parts after every epoch; returns the run dir.

    Over 80 lines: the learner loop, one readable CleanRL-style loop top to bottom.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / CHECKPOINT_FILE
    if not resume and ckpt_path.exists():
        raise FileExistsError(
            f'{out} already holds a run ({CHECKPOINT_FILE}); pass --resume to continue it or '
            f'choose another --out'
        )
    # --- seeding
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)  # exploration + replay sampling
    env_cfg = env_config_of(cfg)
    # --- environment and data
    source_needed = {cfg.feature_source} | ({cfg.aux_target} if cfg.aux == 'jepa' else set())
    for source in source_needed:
        if (train_tables.features if source == 'raw' else train_tables.features_purified) is None:
            raise ValueError(
                f'method {cfg.method!r} needs {source} features, which the train tables lack'
            )
    # the environments the policy is fitted on, and those held out to select it (val_fraction)
    fit_tables, val_tables, fit_idx, val_idx = environment_split(cfg, train_tables)
    if thumbnails is not None and fit_tables is not train_tables:
        thumbnails = thumbnails[fit_idx]
    bank = FeatureBank(fit_tables, thumbnails)
    feature_dim = int(bank.features[cfg.feature_source].shape[-1])
    observation = observation_config_of(cfg)
    venv = VectorAODEnv(fit_tables, cfg.num_envs, env_cfg, observation, seed=cfg.seed)
    # --- networks, replay
    learner = Learner(cfg, feature_dim, TableBackup(fit_tables, cfg) if cfg.full_backup else None)
    replay = SequenceReplay(
        cfg.buffer_size, cfg.t_max, cfg.prioritized, cfg.per_alpha, cfg.per_eps
    )
    b, k = cfg.num_envs, learner.k
    table_rows = round(cfg.table_ratio * cfg.batch_size)  # beside each replay batch
    total_episodes = cfg.epochs * cfg.episodes_per_epoch
    fingerprint = _fingerprint(train_tables)
    # --- loop state
    obs, _ = venv.reset()
    hidden = torch.zeros(1, b, cfg.state_dim)
    slots = SlotHistories(b, cfg.t_max, venv.view)
    counters = {
        'epoch': 0,
        'episodes': 0,
        'env_steps': 0,
        'updates': 0,
        'next_target': cfg.target_update_episodes,
        'credit': 0.0,
        'best_train_return': -math.inf,
        'seconds': 0.0,
    }
    curves: list[dict[str, Any]] = []
    windows: dict[str, list] = {'returns': [], 'reco': [], 'losses': []}
    if resume and ckpt_path.exists():
        state = torch.load(ckpt_path, map_location='cpu', weights_only=True)
        saved_cfg = LearnerConfig.from_dict(dict(state['config']), source=str(ckpt_path))
        if saved_cfg != cfg:
            raise ValueError(
                f'{ckpt_path}: --resume with a different '
                f'config than the run\'s (see {out}/config.json)'
            )
        _check_same_cache(out, train_tables)
        learner.online.load_state_dict(state['online'])
        learner.target.load_state_dict(state['target'])
        if learner.aux is not None:
            learner.aux.load_state_dict(state['aux'])
        if learner.occlusion is not None:
            learner.occlusion.load_state_dict(state['occlusion'])
        learner.optimizer.load_state_dict(state['optimizer'])
        if state.get('average'):
            learner.average = copy.deepcopy(learner.online).requires_grad_(False)
            learner.average.load_state_dict(state['average'])
        replay.load_state_dict(_torch_to_np(state['replay']))
        v = _torch_to_np(state['venv'])
        venv.env[...], venv.view[...], venv.t[...] = v['env'], v['view'], v['t']
        venv.prev_action[...], venv.episode_return[...], venv.episode_distance[...] = (
            v['prev_action'],
            v['episode_return'],
            v['episode_distance'],
        )
        venv._episodes_started = int(v['episodes_started'])
        _set_rng_state(venv.rng, state['venv_rng'])
        _set_rng_state(rng, state['rng'])
        torch.set_rng_state(state['torch_rng'])
        hidden = state['hidden'].clone()
        slots.views[...], slots.actions[...] = (
            state['slot_views'].numpy(),
            state['slot_actions'].numpy(),
        )
        if 'slot_row_ids' in state:  # absent in checkpoints from before mc_mix
            slots.row_ids[...] = state['slot_row_ids'].numpy()
            slots.rewards[...] = state['slot_rewards'].numpy()
        counters = json.loads(state['counters'])
        curves = json.loads(state['curves'])
        windows = json.loads(state['windows'])
        obs = venv.observe()
        log(f'resumed {out} at epoch {counters["epoch"]} ({counters["episodes"]} episodes)')
    else:
        (out / 'config.json').write_text(
            json.dumps(cfg.to_dict(), indent=2, sort_keys=True) + '\n'
        )
        (out / RUN_MANIFEST).write_text(
            json.dumps(
                {
                    'train_fingerprint': fingerprint,
                    'test_fingerprint': _fingerprint(test_tables) if test_tables else None,
                    'train_envs': fit_tables.num_envs,
                    'val_envs': [train_tables.env_names[i] for i in val_idx.tolist()],
                    'test_envs': test_tables.num_envs if test_tables else 0,
                    'feature_dim': feature_dim,
                },
                indent=2,
                sort_keys=True,
                default=str,
            )
            + '\n'
        )
        log(describe(cfg))
    from tensorboardX import SummaryWriter

    writer = SummaryWriter(str(out / 'tb'))
    # running windows for the progress bar and the epoch row (saved in the checkpoint too)
    recent_returns: deque[float] = deque(windows['returns'], maxlen=300)
    recent_reco: deque[float] = deque(windows['reco'], maxlen=300)
    # (rl, aux, occlusion) per update; a checkpoint from before occlusion_aux holds pairs
    loss_log: deque[tuple[float, ...]] = deque(
        ((*x, float('nan'))[:3] for x in windows['losses']), maxlen=200
    )
    bar = tqdm(
        total=total_episodes,
        initial=counters['episodes'],
        desc=f'{cfg.method} seed {cfg.seed}',
        unit='ep',
        disable=not progress,
        dynamic_ncols=True,
    )
    epochs_this_call = 0
    started = time.perf_counter() - counters['seconds']
    epoch_clock = time.perf_counter()
    epoch_marks = (counters['updates'], counters['env_steps'])
    while counters['epoch'] < cfg.epochs:
        # --- act: epsilon-greedy on the online network's joint Q (GRU memory per slot)
        eps = epsilon_at(cfg, counters['episodes'])
        with torch.no_grad():
            agree = None  # a label_input learner's counts, over the views of each episode
            if cfg.label_input:
                env_now = torch.from_numpy(venv.env)[:, None]
                labels = bank.predicted[env_now, torch.from_numpy(slots.views)]
                agree = earlier_same_label(labels, torch.from_numpy(venv.t))
            _, q_type, q_range, new_hidden = learner.online(*obs_tensors(obs, agree), hidden)
        q_joint = DualBranchQ.joint(q_type[:, 0], q_range[:, 0])
        explore = rng.random(b) < eps
        if cfg.mask_moves:  # greedy and random among the actions that stay in the data region
            allowed = venv.action_masks()
            q_joint = q_joint.masked_fill(~torch.from_numpy(allowed), -torch.inf)
            random_actions = np.where(allowed, rng.random((b, k)), -1.0).argmax(1)
        else:
            random_actions = rng.integers(0, k, size=b)
        greedy = q_joint.argmax(dim=1).numpy()
        actions = np.where(explore, random_actions, greedy).astype(np.int64)
        t, envs = venv.t.copy(), venv.env.copy()
        obs, reward, done, _, info = venv.step(actions)
        # --- store (h_t, a_t, R_t, h_{t+1}) as index histories
        views_hist, actions_hist = slots.record(t, actions, info['final_view'])
        slots.note(t, replay.add(envs, views_hist, actions_hist, t, reward, done), reward)
        if cfg.stop_counterfactuals:
            replay.add(*stop_counterfactuals(venv.dynamics, envs, views_hist, actions_hist, t))
        hidden = new_hidden
        ended = np.flatnonzero(done)
        if ended.size:
            hidden[:, torch.from_numpy(done)] = 0.0
            if cfg.mc_mix > 0:  # the returns are read by the mixed target only
                replay.set_returns(*slots.returns(ended, t[ended], cfg.gamma))
            slots.restart(ended, info['view'][ended])
            recent_returns.extend(info['episode_return'][ended].tolist())
            recent_reco.extend(
                (info['recognised'][ended] & ~info['out_of_bounds'][ended]).astype(float).tolist()
            )
        counters['episodes'] += int(ended.size)
        counters['env_steps'] += b
        bar.update(int(ended.size))
        # --- learn
        if len(replay) >= cfg.learning_starts:
            counters['credit'] += b * cfg.updates_per_step
            beta = cfg.per_beta_start + (1 - cfg.per_beta_start) * min(
                1.0, counters['episodes'] / total_episodes
            )
            while counters['credit'] >= 1.0:
                batch = replay.sample(cfg.batch_size, rng, beta)
                if table_rows:
                    extra = table_histories(venv.dynamics, table_rows, cfg.t_max, rng)
                    losses, td = learner.update(concat_batches(batch, extra), bank)
                    td = td[: cfg.batch_size]
                else:
                    losses, td = learner.update(batch, bank)
                replay.update_priorities(batch.index, td)
                loss_log.append((losses.rl, losses.aux, losses.occlusion))
                counters['updates'] += 1
                counters['credit'] -= 1.0
        while counters['episodes'] >= counters['next_target']:  # hard update every N_u episodes
            learner.sync_target()
            counters['next_target'] += cfg.target_update_episodes
        if recent_returns and ended.size:
            bar.set_postfix(
                ret=f'{np.mean(recent_returns):+.3f}',
                reco=f'{np.mean(recent_reco):.2f}',
                eps=f'{eps:.2f}',
                refresh=False,
            )
        # --- epoch end: evaluate on train and test environments, log, checkpoint
        if counters['episodes'] < (counters['epoch'] + 1) * cfg.episodes_per_epoch:
            continue
        counters['epoch'] += 1
        now = time.perf_counter()
        span = max(now - epoch_clock, 1e-9)
        policy = LearnedPolicy(learner.acting_network(counters['epoch']), cfg, fingerprint)
        known = {}  # the held-out summary the stop-bias sweep already made
        if cfg.calibrate_stop:
            policy.stop_bias, known['val'] = calibrate_stop_bias(policy, val_tables, cfg)
        row: dict[str, Any] = {
            'epoch': counters['epoch'],
            'episodes': counters['episodes'],
            'env_steps': counters['env_steps'],
            'updates': counters['updates'],
            'epsilon': eps,
            'loss_rl': float(np.mean([x[0] for x in loss_log])) if loss_log else float('nan'),
            'loss_aux': float(np.mean([x[1] for x in loss_log])) if loss_log else float('nan'),
            'loss_occlusion': (
                float(np.mean([x[2] for x in loss_log])) if loss_log else float('nan')
            ),
            'train_episode_return': float(np.mean(recent_returns))
            if recent_returns
            else float('nan'),
            'seconds': now - started,
            'updates_per_s': (counters['updates'] - epoch_marks[0]) / span,
            'steps_per_s': (counters['env_steps'] - epoch_marks[1]) / span,
            'stop_bias': policy.stop_bias,
        }
        row.update(
            evaluate_parts(
                policy, {'train': fit_tables, 'val': val_tables, 'test': test_tables}, cfg, known
            )
        )
        curves.append(row)
        _log_epoch(writer, row)
        write_curves(out, curves)
        learner.online.train()
        policy.save(out / 'last_policy.pt', extra={'epoch': counters['epoch']})
        select_on = selection_part(val_tables is not None)
        score = selection_score(row, select_on)
        # ('best_train_return' keeps its name for checkpoints of earlier runs; it is the best
        # score of the selection part)
        if score > counters['best_train_return'] or not (out / POLICY_FILE).exists():
            counters['best_train_return'] = score
            policy.save(
                out / POLICY_FILE,
                extra={'epoch': counters['epoch'], 'selected_by': f'{select_on} strict return'},
            )
        counters['seconds'] = time.perf_counter() - started
        windows = {
            'returns': list(recent_returns),
            'reco': list(recent_reco),
            'losses': [list(x) for x in loss_log],
        }
        _save_checkpoint(
            ckpt_path, cfg, learner, replay, venv, rng, hidden, slots, counters, curves, windows
        )
        tqdm.write(_epoch_line(row)) if progress else log(_epoch_line(row))
        epoch_clock, epoch_marks = (
            time.perf_counter(),
            (counters['updates'], counters['env_steps']),
        )
        epochs_this_call += 1
        if stop_after_epochs is not None and epochs_this_call >= stop_after_epochs:
            break
    bar.close()
    writer.close()
    plot_curves(out, curves, cfg.method)
    return out


def _save_checkpoint(
    path: Path,
    cfg,
    learner: Learner,
    replay,
    venv,
    rng,
    hidden,
    slots: SlotHistories,
    counters,
    curves,
    windows,
) -> None:
    state = {
        'config': cfg.to_dict(),
        'online': learner.online.state_dict(),
        'target': learner.target.state_dict(),
        'aux': learner.aux.state_dict() if learner.aux is not None else {},
        'occlusion': learner.occlusion.state_dict() if learner.occlusion is not None else {},
        'optimizer': learner.optimizer.state_dict(),
        'average': learner.average.state_dict() if learner.average is not None else {},
        'replay': _np_to_torch(replay.state_dict()),
        'venv': _np_to_torch(
            {
                'env': venv.env,
                'view': venv.view,
                't': venv.t,
                'prev_action': venv.prev_action,
                'episode_return': venv.episode_return,
                'episode_distance': venv.episode_distance,
                'episodes_started': venv._episodes_started,
            }
        ),
        'venv_rng': _rng_state(venv.rng),
        'rng': _rng_state(rng),
        'torch_rng': torch.get_rng_state(),
        'hidden': hidden.clone(),
        'slot_views': torch.from_numpy(slots.views.copy()),
        'slot_actions': torch.from_numpy(slots.actions.copy()),
        'slot_row_ids': torch.from_numpy(slots.row_ids.copy()),
        'slot_rewards': torch.from_numpy(slots.rewards.copy()),
        'counters': json.dumps(counters),
        'curves': json.dumps(curves),
        'windows': json.dumps(windows),
    }
    atomic_write(path, lambda f: torch.save(state, f))


def _epoch_line(row: dict[str, Any]) -> str:
    def f(key: str) -> str:
        v = row.get(key)
        return '-' if v is None else f'{v:+.3f}' if 'return' in key else f'{v:.3f}'

    return (
        f'epoch {row["epoch"]:>3} episodes {row["episodes"]:>7} updates {row["updates"]:>6} '
        f'eps {row["epsilon"]:.2f} | train return {f("train_return")} reco '
        f'{f("train_recognition_rate")}'
        + (f' | val return {f("val_return")}' if row.get('val_return') is not None else '')
        + f' | test return {f("test_return")} reco '
        f'{f("test_recognition_rate")} strict {f("test_strict_recognition_rate")} dist '
        f'{f("test_distance")} | {row["updates_per_s"]:.0f} upd/s {row["steps_per_s"]:.0f} steps/s'
    )


def _log_epoch(writer, row: dict[str, Any]) -> None:
    step = row['episodes']
    for key, value in row.items():
        if (
            key not in ('epoch', 'episodes')
            and isinstance(value, (int, float))
            and math.isfinite(value)  # a switch that is off logs NaN (loss_occlusion): no point
        ):
            group = (
                'eval'
                if key.startswith(('train_', 'val_', 'test_')) and key != 'train_episode_return'
                else 'train'
            )
            writer.add_scalar(f'{group}/{key}', value, step)
    writer.flush()


def write_curves(out: Path, curves: list[dict[str, Any]]) -> None:
    names = list(CURVE_FIELDS) + [f'{p}_{k}' for p in EVAL_PARTS for k in EVAL_FIELDS]
    tmp = out / 'curves.csv.tmp'
    with tmp.open('w', newline='') as fh:
        w = csv.DictWriter(fh, fieldnames=names, extrasaction='ignore')
        w.writeheader()
        for row in curves:
            w.writerow(row)
    tmp.replace(out / 'curves.csv')


def plot_curves(out: Path, curves: list[dict[str, Any]], title: str) -> None:
    """Fig. 16 style: return / recognition / distance
    over training episodes, train solid, val dotted, test dashed."""
    if not curves:
        return
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    x = [r['episodes'] for r in curves]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for ax, key, label in zip(
        axes,
        ('return', 'recognition_rate', 'distance'),
        ('return', 'recognition rate', 'movement distance'),
    ):
        for part, style, colour in (
            ('train', '-', 'C0'),
            ('val', ':', 'C1'),
            ('test', '--', 'C2'),
        ):
            y = [r.get(f'{part}_{key}') for r in curves]
            if any(v is not None for v in y):  # one colour per part in every panel
                ax.plot(
                    x, [np.nan if v is None else v for v in y], style, color=colour, label=part
                )
        if not ax.lines:  # the paper metric excludes out-of-bounds episodes: all may be
            ax.text(0.5, 0.5, 'no in-bounds episode', ha='center', transform=ax.transAxes)
        ax.set_xlabel('training episodes')
        ax.set_title(label)
        ax.grid(alpha=0.3)
    labelled = [ax for ax in axes if ax.lines]
    if labelled:
        labelled[0].legend()
    fig.suptitle(title)
    # a fixed layout for this fixed figure: tight_layout drew it once more only to measure it
    # (0.37 s of a 1.9 s smoke training)
    fig.subplots_adjust(left=0.05, right=0.99, bottom=0.15, top=0.83, wspace=0.2)
    fig.savefig(out / 'curves.png', dpi=110)
    plt.close(fig)
