"""SB3 DQN on the flat ``Discrete(7*A)`` Gymnasium env:
what a user would pick instead of writing WMPL.

Stable-Baselines3's DQN (``MultiInputPolicy`` over the observation dict: raw frozen-backbone
features, bbox, azimuth, previous action and step, no recurrent memory) gets the same
environment-step budget and the paper's DQN settings where SB3 has them (gamma, replay size,
learning starts, batch, learning rate, target update period converted from episodes to steps).
Like our learners it is evaluated greedily after every epoch (``total_timesteps / epochs``
steps) on the train, val (``val_fraction``) and test environments with the shared evaluator
(``curves.csv``, ``curves.png``), and the policy file is the epoch with the best strict return
on the train environments (val if held out; never test), ``sb3_last_policy.pt`` the last one.
Only the policy network's ``state_dict`` is saved (``sb3_policy.pt``, loaded with
``weights_only=True``): SB3's own zip unpickles Python objects, which a results folder must
never make us run.
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ludo_policy.evaluate import StepContext
from ludo_policy.methods import SB3_METHODS  # torch-free, so `ludo demo` can read it too
from ludo_sim.aod.core import EnvConfig
from ludo_sim.aod.observation import ObservationConfig
from ludo_sim.aod.tables import ViewTables

SB3_FILE = 'sb3_policy.pt'
SB3_LAST_FILE = 'sb3_last_policy.pt'
SB3_FORMAT = 'ludo-sb3-dqn'


def is_sb3_run(path: str | Path) -> bool:
    """Whether ``path`` is an SB3 run directory or its policy file (not a LUDO learner's)."""
    path = Path(path)
    return (path / SB3_FILE).is_file() or path.name == SB3_FILE


def sb3_method(confidence: bool) -> str:
    """The SB3 row a policy observing (or not) the confidence belongs to."""
    return next(
        m for m, f in SB3_METHODS.items() if f.get('confidence_input', False) == confidence
    )


def observation_config(confidence: bool = False) -> ObservationConfig:
    """What SB3 DQN observes: raw features, bbox, azimuth, previous action, step (+ confidence)."""
    return ObservationConfig(mode='features', feature_source='raw', confidence=confidence)


def _sb3_env(tables: ViewTables, env_cfg: EnvConfig, confidence: bool, seed: int):
    """The Gymnasium env SB3 trains on. SB3's MultiInputPolicy cannot flatten the env's 0-d
    ``confidence`` Box, so it sees it as shape (1,) (``_as_sb3`` does the same to a batch)."""
    import gymnasium as gym
    from gymnasium import spaces

    from ludo_sim.aod.gym_env import LudoAODEnv

    env = LudoAODEnv(tables, env_cfg, observation_config(confidence), seed=seed)
    if not confidence:
        return env

    class ConfidenceAsVector(gym.ObservationWrapper):
        def __init__(self, inner):
            super().__init__(inner)
            items = dict(inner.observation_space.spaces)
            items['confidence'] = spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
            self.observation_space = spaces.Dict(items)

        def observation(self, observation):
            return {**observation, 'confidence': np.reshape(observation['confidence'], (1,))}

    return ConfidenceAsVector(env)


def _as_sb3(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A batch of evaluator observations in the shapes SB3's policy takes."""
    out = {k: np.asarray(v) for k, v in obs.items()}
    if 'confidence' in out:
        out['confidence'] = out['confidence'].reshape(-1, 1)
    return out


MEAN_EPISODE_STEPS = 2.5  # converts the learners' episode budgets into SB3's step budget


def sb3_settings(cfg: Any) -> dict[str, Any]:
    """SB3 DQN arguments matching a ``LearnerConfig`` budget."""
    steps = int(cfg.epochs * cfg.episodes_per_epoch * MEAN_EPISODE_STEPS)
    return {
        'total_timesteps': steps,
        'gamma': cfg.gamma,
        'learning_rate': cfg.lr,
        'buffer_size': cfg.buffer_size,
        'learning_starts': cfg.learning_starts,
        'batch_size': cfg.batch_size,
        'target_update_interval': int(cfg.target_update_episodes * MEAN_EPISODE_STEPS),
        'train_freq': max(1, int(round(1 / cfg.updates_per_step))),
        'exploration_final_eps': cfg.eps_end,
        'exploration_fraction': min(
            1.0, 3 * cfg.eps_decay_episodes / (cfg.epochs * cfg.episodes_per_epoch)
        ),
        'net_arch': [cfg.head_hidden, cfg.head_hidden],
    }


def _model(env, settings: dict[str, Any], seed: int):
    from stable_baselines3 import DQN

    kwargs = {k: v for k, v in settings.items() if k not in ('total_timesteps', 'net_arch')}
    return DQN(
        'MultiInputPolicy',
        env,
        policy_kwargs={'net_arch': list(settings['net_arch'])},
        seed=seed,
        verbose=0,
        device='cpu',
        **kwargs,
    )


def _epoch_row(callback: Any, epoch: int) -> dict[str, Any]:
    """The curves row of an SB3 epoch end, in the learner loop's columns (SB3 reports no
    losses): counts, epsilon, the recent training return and the rates since the last end."""
    now = time.perf_counter()
    span = max(now - callback.clock, 1e-9)
    updates = int(callback.model._n_updates)
    returns = callback.returns
    return {
        'epoch': epoch,
        'episodes': callback.episodes,
        'env_steps': callback.num_timesteps,
        'updates': updates,
        'epsilon': float(callback.model.exploration_rate),
        'loss_rl': None,
        'loss_aux': None,
        'loss_occlusion': None,
        'train_episode_return': float(np.mean(returns)) if returns else None,
        'seconds': now - callback.started,
        'updates_per_s': (updates - callback.marks[0]) / span,
        'steps_per_s': (callback.num_timesteps - callback.marks[1]) / span,
    }


def _epoch_callback(
    cfg: Any,
    parts: dict[str, ViewTables | None],
    out: Path,
    save,
):
    """The SB3 callback evaluating the current model at each epoch boundary (see train_sb3)."""
    from stable_baselines3.common.callbacks import BaseCallback

    from ludo_policy.learners.loop import (
        evaluate_parts,
        plot_curves,
        selection_part,
        selection_score,
        write_curves,
    )

    class EpochEvaluation(BaseCallback):
        """Every ``total_timesteps / epochs`` steps: a greedy evaluation of the current model
        through the shared evaluator (its own seeded environments; SB3's random streams are
        not touched), a curves row, and the policy file when the selection score is the best."""

        def __init__(self, total_timesteps: int):
            super().__init__()
            self.total = total_timesteps
            self.curves: list[dict[str, Any]] = []
            self.episodes = 0
            self.returns: deque[float] = deque(maxlen=300)  # as the loop's progress window
            self.select_on = selection_part(parts.get('val') is not None)
            self.best = -math.inf
            self.best_epoch: int | None = None

        def _on_training_start(self) -> None:
            self.started = self.clock = time.perf_counter()
            self.marks = (0, 0)  # updates, env steps at the last epoch end

        def _boundary(self, epoch: int) -> int:
            return epoch * self.total // cfg.epochs

        def _on_step(self) -> bool:
            done = np.asarray(self.locals['dones'], dtype=bool)
            self.episodes += int(done.sum())
            for info, ended in zip(self.locals['infos'], done):
                if ended:  # the info of the terminal step (SB3 resets after it)
                    self.returns.append(float(info['return']))
            while len(self.curves) < cfg.epochs and self.num_timesteps >= self._boundary(
                len(self.curves) + 1
            ):
                self._end_epoch(len(self.curves) + 1)
            # stop at the budget: SB3 would finish its train_freq rollout past it and update
            # once more, leaving a model that no epoch evaluated
            return len(self.curves) < cfg.epochs

        def _end_epoch(self, epoch: int) -> None:
            row = _epoch_row(self, epoch)
            updates = row['updates']
            policy = SB3Policy.from_model(self.model, cfg.confidence_input)
            row.update(evaluate_parts(policy, parts, cfg))
            self.curves.append(row)
            write_curves(out, self.curves)
            save(out / SB3_LAST_FILE, {'epoch': epoch})
            score = selection_score(row, self.select_on)
            if score > self.best or self.best_epoch is None:  # ties keep the earlier epoch
                self.best, self.best_epoch = score, epoch
                save(
                    out / SB3_FILE,
                    {'epoch': epoch, 'selected_by': f'{self.select_on} strict return'},
                )
            self.clock, self.marks = time.perf_counter(), (updates, self.num_timesteps)

        def _on_training_end(self) -> None:
            plot_curves(out, self.curves, sb3_method(cfg.confidence_input))

    return EpochEvaluation


def train_sb3(
    cfg: Any,
    train_tables: ViewTables,
    out_dir: str | Path,
    progress: bool = True,
    test_tables: ViewTables | None = None,
) -> Path:
    """Train SB3 DQN with the budget of ``cfg`` (a LearnerConfig), evaluating after every
    epoch; writes ``sb3_policy.pt`` (the selected epoch), ``sb3_last_policy.pt``,
    ``curves.csv``, ``curves.png``, ``sb3.json`` and, last (the run is complete once it is
    there), ``config.json`` like the learners' runs."""
    from ludo_policy.learners.config import env_config_of
    from ludo_policy.learners.loop import environment_split

    torch.set_num_threads(cfg.threads)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env_cfg = env_config_of(cfg)
    # the environments fitted on and those held out to select the epoch, as the learners do
    fit_tables, val_tables, _, val_idx = environment_split(cfg, train_tables)
    env = _sb3_env(fit_tables, env_cfg, cfg.confidence_input, cfg.seed)
    settings = sb3_settings(cfg)
    model = _model(env, settings, cfg.seed)
    fingerprint = json.dumps((train_tables.meta or {}).get('fingerprint'), sort_keys=True)

    def save(path: Path, extra: dict[str, Any]) -> None:
        torch.save(
            {
                'format': SB3_FORMAT,
                'settings': json.dumps(settings),
                'env_config': json.dumps(env_cfg.to_dict()),
                'seed': cfg.seed,
                'confidence': bool(cfg.confidence_input),
                'state_dict': model.policy.state_dict(),
                'cache_fingerprint': fingerprint,
                **extra,
            },
            path,
        )

    parts = {'train': fit_tables, 'val': val_tables, 'test': test_tables}
    callback = _epoch_callback(cfg, parts, out, save)(settings['total_timesteps'])
    from stable_baselines3.common.logger import Logger

    # a logger with no outputs: SB3's default one makes an empty SB3-<date> folder in the temp
    # directory on every run (our curves are curves.csv and the run's own files)
    model.set_logger(Logger(folder=None, output_formats=[]))
    started = time.perf_counter()
    model.learn(total_timesteps=settings['total_timesteps'], callback=callback, progress_bar=False)
    seconds = time.perf_counter() - started
    (out / 'sb3.json').write_text(
        json.dumps(
            {
                'settings': settings,
                'seconds': seconds,
                'steps_per_s': settings['total_timesteps'] / seconds,
                'selected_epoch': callback.best_epoch,
                'selected_by': f'{callback.select_on} strict return',
                'val_envs': [train_tables.env_names[i] for i in val_idx.tolist()],
            },
            indent=2,
        )
        + '\n'
    )
    (out / 'config.json').write_text(json.dumps(cfg.to_dict(), indent=2, sort_keys=True) + '\n')
    return out


class SB3Policy:
    """An SB3 DQN policy network acting greedily on the evaluator's batched observations:
    ``SB3Policy(path, tables)`` loads a saved one, ``SB3Policy.from_model(model)`` wraps a
    model in memory (the per-epoch evaluation while training)."""

    def __init__(self, path: str | Path, tables: ViewTables):
        file = Path(path) / SB3_FILE if Path(path).is_dir() else Path(path)
        payload = torch.load(file, map_location='cpu', weights_only=True)
        if payload.get('format') != SB3_FORMAT:
            raise ValueError(f'{file}: not a LUDO SB3 policy file')
        settings = json.loads(payload['settings'])
        env_cfg = json.loads(payload['env_config'])
        config = EnvConfig(
            t_max=env_cfg['t_max'], max_range=env_cfg['max_range'], oob=env_cfg['oob']
        )
        self._observe(bool(payload.get('confidence', False)))  # absent in older files: False
        env = _sb3_env(tables, config, self.observation.confidence, seed=0)
        self.model = _model(
            env, {**settings, 'learning_starts': 0, 'buffer_size': 1}, int(payload['seed'])
        )
        self.model.policy.load_state_dict(payload['state_dict'])
        self.model.policy.set_training_mode(False)

    @classmethod
    def from_model(cls, model: Any, confidence: bool = False) -> SB3Policy:
        """Wrap an in-memory SB3 DQN (not copied: it acts with the model's current weights)."""
        policy = cls.__new__(cls)
        policy.model = model
        policy._observe(confidence)
        return policy

    def _observe(self, confidence: bool) -> None:
        """Set ``observation`` (what the evaluator builds for it) and ``name``."""
        self.observation = observation_config(confidence)
        self.name = sb3_method(confidence)

    def reset(self, num_envs: int, seed: int) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray], ctx: StepContext) -> np.ndarray:
        # greedy on the Q-network, as SB3's predict(deterministic=True) does, keeping the values
        # (last_q, as LearnedPolicy) and leaving SB3's exploration random streams untouched
        tensor, _ = self.model.policy.obs_to_tensor(_as_sb3(obs))
        with torch.no_grad():
            q = self.model.q_net(tensor)
        self.last_q = q.numpy().astype(np.float32)
        return q.argmax(dim=1).numpy().astype(np.int64).reshape(-1)
