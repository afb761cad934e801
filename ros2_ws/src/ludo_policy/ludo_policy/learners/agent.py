"""``LearnedPolicy``: a trained Q-network as a policy
for the evaluator, ``ludo run`` and the policy node.

It sees only what a drone sees (the observation dict: frozen-backbone features of the current
slice, bbox, azimuth, previous action), keeps one GRU memory per slot and resets slot b where
``ctx.t[b] == 0`` (a new episode started there). Acting is greedy by default (``epsilon``
for exploration). A run's ``policy.pt`` alone is enough to act: it holds the network, the
learner config and the fingerprint of the cache the features came from, so a policy is never
silently fed features of another backbone or purifier (``check_tables``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ludo_msgs_py.actions import stop_mask
from ludo_policy.learners.config import LearnerConfig, env_config_of  # noqa: F401 (re-exported)
from ludo_policy.learners.networks import (
    DualBranchQ,
    QNetwork,
    earlier_same_label,
    with_extra_inputs,
)
from ludo_sim.aod.observation import ObservationConfig
from ludo_sim.files import atomic_write

POLICY_FILE = 'policy.pt'
CHECKPOINT_FORMAT = 'ludo-learned-policy'
CHECKPOINT_VERSION = 1
# Fingerprint parts that decide what the features mean; paths are where, not what.
FEATURE_KEYS = ('backbone', 'purifier')


class PolicyLoadError(ValueError):
    """A policy file that is missing, unreadable or incompatible with the tables it is given."""


def build_network(cfg: LearnerConfig, feature_dim: int) -> QNetwork:
    from ludo_msgs_py.actions import num_actions

    return QNetwork(
        feature_dim,
        num_actions(cfg.max_range),
        cfg.max_range,
        cfg.image_hidden,
        cfg.small_hidden,
        cfg.state_dim,
        cfg.head_hidden,
        cfg.confidence_input,
        cfg.image_norm,
        cfg.q_head,
        cfg.label_input,
        cfg.label_onehot,
    )


def observation_config_of(cfg: LearnerConfig) -> ObservationConfig:
    """What a learner of ``cfg`` observes (the same for training, evaluation and the node)."""
    return ObservationConfig(
        mode='features',
        feature_source=cfg.feature_source,
        confidence=cfg.confidence_input,
        predicted=cfg.label_input,
    )


def obs_tensors(
    obs: dict[str, np.ndarray], agree: torch.Tensor | np.ndarray | None = None
) -> tuple[torch.Tensor, ...]:
    """One step of the batched observation dict -> encoder inputs with a T = 1 axis; ``agree``
    [B]: a label_input policy's counts of earlier views with the observed label."""

    def column(key: str, dtype: Any) -> torch.Tensor | None:  # [B, 1] where observed
        if key not in obs:
            return None
        return torch.from_numpy(np.asarray(obs[key], dtype=dtype)).reshape(-1, 1)

    feats = with_extra_inputs(
        torch.from_numpy(np.asarray(obs['features'], dtype=np.float32))[:, None],
        column('confidence', np.float32),  # a confidence_input learner's column
        column('predicted', np.int64),  # a label_input learner's one-hot ...
        None if agree is None else torch.as_tensor(agree).reshape(-1, 1),  # ... and agreement
    )
    bbox = torch.from_numpy(np.asarray(obs['bbox'], dtype=np.float32))[:, None]
    az = torch.from_numpy(np.asarray(obs['azimuth'], dtype=np.float32))[:, None]
    prev = torch.from_numpy(np.asarray(obs['prev_action'], dtype=np.int64))[:, None]
    return feats, bbox, az, prev


def _feature_part(fingerprint: dict[str, Any] | None) -> dict[str, Any]:
    def strip(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: strip(v) for k, v in value.items() if k != 'path'}
        return value

    return {k: strip((fingerprint or {}).get(k)) for k in FEATURE_KEYS}


class LearnedPolicy:
    """Greedy (or epsilon-greedy) recurrent Q-policy over the evaluator's observation dicts."""

    def __init__(
        self,
        network: QNetwork,
        config: LearnerConfig,
        cache_fingerprint: dict[str, Any] | None = None,
        epsilon: float = 0.0,
        name: str | None = None,
        stop_bias: float = 0.0,
    ):
        self.network = network.eval()
        # added to the stop actions' values before the argmax (``calibrate_stop``; 0 = none)
        self.stop_bias = float(stop_bias)
        self.is_stop = torch.tensor(stop_mask(config.max_range))
        self.config = config
        self.cache_fingerprint = cache_fingerprint
        self.epsilon = float(epsilon)
        self.name = name or config.method
        self.env_config = env_config_of(config)
        self.observation = observation_config_of(config)
        self.hidden: torch.Tensor | None = None
        # label_input: each slot's predicted classes so far in its episode [B, T_max + 1]
        self.labels: torch.Tensor | None = None
        self.last_q: np.ndarray | None = None
        self.rng = np.random.default_rng(0)

    # ---------------------------------------------------------------- evaluator protocol
    def reset(self, num_envs: int, seed: int) -> None:
        self.hidden = torch.zeros(1, int(num_envs), self.config.state_dim)
        self.labels = torch.full((int(num_envs), self.config.t_max + 1), -1, dtype=torch.int64)
        self.rng = np.random.default_rng(seed)

    @torch.no_grad()
    def act(self, obs: dict[str, np.ndarray], ctx: Any) -> np.ndarray:
        b = int(np.asarray(obs['bbox']).shape[0])
        if self.hidden is None or self.hidden.shape[1] != b:
            self.reset(b, 0)
        if self.config.confidence_input and 'confidence' not in obs:
            raise ValueError(
                f'policy {self.name!r} also observes the classifier\'s confidence '
                '(confidence_input), which this observation lacks '
                '(ObservationConfig(confidence=True))'
            )
        if self.config.label_input and 'predicted' not in obs:
            raise ValueError(
                f'policy {self.name!r} also observes the classifier\'s predicted class '
                '(label_input), which this observation lacks (ObservationConfig(predicted=True))'
            )
        new = torch.from_numpy(np.asarray(ctx.t) == 0)
        self.hidden[:, new] = 0.0
        agree = None
        if self.config.label_input:
            t = torch.from_numpy(np.asarray(ctx.t, dtype=np.int64)).reshape(-1)
            self.labels[new] = -1
            self.labels[torch.arange(b), t] = torch.as_tensor(obs['predicted']).reshape(-1)
            agree = earlier_same_label(self.labels, t)
        _, q_type, q_range, self.hidden = self.network(*obs_tensors(obs, agree), self.hidden)
        q = DualBranchQ.joint(q_type[:, 0], q_range[:, 0])
        # the network's values (additive: policy_core.split_q recovers the two branches)
        self.last_q = q.numpy().astype(np.float32)
        if self.stop_bias:
            q = q + self.stop_bias * self.is_stop
        masked = self.env_config.oob == 'mask' or self.config.mask_moves
        if masked and getattr(ctx, 'action_mask', None) is not None:
            q = q.masked_fill(
                ~torch.from_numpy(np.asarray(ctx.action_mask, dtype=bool)), -torch.inf
            )
        actions = q.argmax(dim=1).numpy().astype(np.int64)
        if self.epsilon > 0:
            explore = self.rng.random(b) < self.epsilon
            actions[explore] = self.rng.integers(0, q.shape[1], size=int(explore.sum()))
        return actions

    # ---------------------------------------------------------------- files
    def check_tables(self, tables: Any) -> None:
        """Refuse tables whose features come from another backbone/purifier than training's."""
        if self.cache_fingerprint is None:
            return
        theirs = (tables.meta or {}).get('fingerprint')
        if theirs is None:
            return  # hand-made tables (tests) carry no fingerprint
        mine, other = _feature_part(self.cache_fingerprint), _feature_part(theirs)
        if mine != other:
            diff = [k for k in FEATURE_KEYS if mine.get(k) != other.get(k)]
            raise PolicyLoadError(
                f'policy {self.name!r} was trained on features of '
                f'{json.dumps({k: mine[k] for k in diff})}, but these tables hold features of '
                f'{json.dumps({k: other[k] for k in diff})}; rebuild the cache with the training '
                'backbone/purifier or retrain the policy'
            )
        if (
            tables.feature_dim is not None
            and tables.feature_dim != self.network.encoder.feature_dim
        ):
            raise PolicyLoadError(
                f'policy expects {self.network.encoder.feature_dim}-d features, the tables have '
                f'{tables.feature_dim}-d'
            )

    def save(self, path: str | Path, extra: dict[str, Any] | None = None) -> Path:
        path = Path(path)
        payload = {
            'format': CHECKPOINT_FORMAT,
            'version': CHECKPOINT_VERSION,
            'config': self.config.to_dict(),
            'feature_dim': self.network.encoder.feature_dim,
            'model': self.network.state_dict(),
            'cache_fingerprint': json.dumps(self.cache_fingerprint, sort_keys=True),
            'extra': json.dumps(extra or {}, sort_keys=True),
            'stop_bias': self.stop_bias,
        }
        return atomic_write(path, lambda f: torch.save(payload, f))

    @classmethod
    def load(cls, path: str | Path, epsilon: float = 0.0) -> LearnedPolicy:
        """From a run directory (its policy.pt) or a policy file."""
        path = Path(path)
        file = path / POLICY_FILE if path.is_dir() else path
        if not file.is_file():
            raise PolicyLoadError(
                f'{file}: no such policy file (train one with `ludo policy train ... --out RUN/`)'
            )
        try:
            payload = torch.load(file, map_location='cpu', weights_only=True)
        except Exception as exc:  # noqa: BLE001 - any unpickling problem is a bad file
            raise PolicyLoadError(
                f'{file}: not a readable policy file ({type(exc).__name__}: {exc})'
            ) from None
        if not isinstance(payload, dict) or payload.get('format') != CHECKPOINT_FORMAT:
            raise PolicyLoadError(
                f'{file}: not a LUDO learned-policy file (format field missing or different)'
            )
        if payload.get('version') != CHECKPOINT_VERSION:
            raise PolicyLoadError(
                f'{file}: policy file version {payload.get("version")!r} is not supported '
                f'(this build reads version {CHECKPOINT_VERSION})'
            )
        config = LearnerConfig.from_dict(dict(payload['config']), source=str(file))
        network = build_network(config, int(payload['feature_dim']))
        try:
            network.load_state_dict(payload['model'])
        except RuntimeError as exc:
            raise PolicyLoadError(
                f'{file}: network weights do not fit its config: {exc}'
            ) from None
        fingerprint = json.loads(payload.get('cache_fingerprint') or 'null')
        stop_bias = float(payload.get('stop_bias', 0.0))  # absent in files from before it
        return cls(network, config, fingerprint, epsilon=epsilon, stop_bias=stop_bias)
