"""SB3 DQN on the flat ``Discrete(7*A)`` Gymnasium env:
what a user would pick instead of writing WMPL.

Stable-Baselines3's DQN (``MultiInputPolicy`` over the observation dict: raw frozen-backbone
features, bbox, azimuth, previous action and step, no recurrent memory) gets the same
environment-step budget and the paper's DQN settings where SB3 has them (gamma, replay size,
learning starts, batch, learning rate, target update period converted from episodes to steps).
Only the policy network's ``state_dict`` is saved (``sb3_policy.pt``, loaded with
``weights_only=True``): SB3's own zip unpickles Python objects, which a results folder must
never make us run.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ludo_policy.evaluate import StepContext
from ludo_sim.aod.core import EnvConfig
from ludo_sim.aod.observation import ObservationConfig
from ludo_sim.aod.tables import ViewTables

SB3_FILE = 'sb3_policy.pt'
SB3_FORMAT = 'ludo-sb3-dqn'
OBSERVATION = ObservationConfig(mode='features', feature_source='raw')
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


def train_sb3(
    cfg: Any, train_tables: ViewTables, out_dir: str | Path, progress: bool = True
) -> Path:
    """Train SB3 DQN with the budget of ``cfg`` (a LearnerConfig);
    writes ``sb3_policy.pt`` + ``sb3.json``."""
    from ludo_policy.learners.config import env_config_of
    from ludo_sim.aod.gym_env import LudoAODEnv

    torch.set_num_threads(cfg.threads)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env_cfg = env_config_of(cfg)
    env = LudoAODEnv(train_tables, env_cfg, OBSERVATION, seed=cfg.seed)
    settings = sb3_settings(cfg)
    model = _model(env, settings, cfg.seed)
    started = time.perf_counter()
    model.learn(total_timesteps=settings['total_timesteps'], progress_bar=False)
    seconds = time.perf_counter() - started
    torch.save(
        {
            'format': SB3_FORMAT,
            'settings': json.dumps(settings),
            'env_config': json.dumps(env_cfg.to_dict()),
            'seed': cfg.seed,
            'state_dict': model.policy.state_dict(),
            'cache_fingerprint': json.dumps(
                (train_tables.meta or {}).get('fingerprint'), sort_keys=True
            ),
        },
        out / SB3_FILE,
    )
    (out / 'sb3.json').write_text(
        json.dumps(
            {
                'settings': settings,
                'seconds': seconds,
                'steps_per_s': settings['total_timesteps'] / seconds,
            },
            indent=2,
        )
        + '\n'
    )
    return out


class SB3Policy:
    """A saved SB3 DQN policy network acting greedily on the evaluator's batched observations."""

    name = 'sb3-dqn'

    def __init__(self, path: str | Path, tables: ViewTables):
        from ludo_sim.aod.gym_env import LudoAODEnv

        file = Path(path) / SB3_FILE if Path(path).is_dir() else Path(path)
        payload = torch.load(file, map_location='cpu', weights_only=True)
        if payload.get('format') != SB3_FORMAT:
            raise ValueError(f'{file}: not a LUDO SB3 policy file')
        settings = json.loads(payload['settings'])
        env_cfg = json.loads(payload['env_config'])
        config = EnvConfig(
            t_max=env_cfg['t_max'], max_range=env_cfg['max_range'], oob=env_cfg['oob']
        )
        env = LudoAODEnv(tables, config, OBSERVATION, seed=0)
        self.model = _model(
            env, {**settings, 'learning_starts': 0, 'buffer_size': 1}, int(payload['seed'])
        )
        self.model.policy.load_state_dict(payload['state_dict'])
        self.model.policy.set_training_mode(False)
        self.observation = OBSERVATION

    def reset(self, num_envs: int, seed: int) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray], ctx: StepContext) -> np.ndarray:
        actions, _ = self.model.predict(
            {k: np.asarray(v) for k, v in obs.items()}, deterministic=True
        )
        return np.asarray(actions, dtype=np.int64).reshape(-1)
