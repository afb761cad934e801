"""Auxiliary world-model losses (paper Table IV), one protocol and a registry by name.

Every loss is an ``nn.Module`` built from ``(config, dims)`` whose ``forward(batch)`` returns
a scalar from an ``AuxBatch``. Losses that regress something about o_{t+1} are masked where
the transition is terminal (an out-of-bounds move has no next observation; the issue's
common rule masks stop and the T_max-th decision too). Targets are never back-propagated
into: frozen cached features, the target network's states, or stored thumbnails (SPR).

- ``jepa``      l_psi(s_t, a_t) regresses the frozen-backbone features of o_{t+1} (raw or
                scene-purified: JEPA / JEPA-IT / AOD-JEPA, eq. 9).
- ``forward``   l_psi(s_t, a_t) regresses the target
encoder's state s_{t+1} (latent forward model).
- ``reward``    l_psi(s_t, a_t) regresses R_t (every step: its target always exists).
- ``inverse``   an MLP on (s_t, s_{t+1}) classifies a_t (type and range cross-entropy).
- ``contrastive`` InfoNCE between s_t and the state of a feature-masked copy of the same
                history; the other histories of the batch are the negatives (JEA).
- ``pixel``     predictive coding: l_psi(s_t, a_t) reconstructs o_{t+1}'s thumbnail (pixels).

``OcclusionLoss`` (``occlusion_aux`` > 0, with any of the above; not in the paper) classifies
the next view's annotated occlusion level from (s_t, a_t): where a move leads to a clearer view.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import nn
from torch.nn import functional as F

from ludo_msgs_py.actions import NUM_TYPES
from ludo_policy.learners.config import LearnerConfig
from ludo_policy.learners.networks import Predictor
from ludo_sim.annotations import OCCLUSION_LEVELS


@dataclass
class AuxBatch:
    states: torch.Tensor  # [B, L, H] online encoder states over the history
    target_states: torch.Tensor  # [B, L, H] target encoder states (no grad)
    t: torch.Tensor  # [B] step of the transition
    action: torch.Tensor  # [B] a_t (flat)
    reward: torch.Tensor  # [B] R_t
    has_next: torch.Tensor  # [B] float, 1 where o_{t+1} is a real next observation (not terminal)
    # 'raw' | 'purified' | 'thumbnail' -> [B, ...] of o_{t+1}
    next_target: Callable[[str], torch.Tensor]
    # states of augmented inputs
    reencode: Callable[[Callable[[torch.Tensor], torch.Tensor]], torch.Tensor]
    # [B] int64 annotated occlusion level of o_{t+1} (index into OCCLUSION_LEVELS; any value
    # where has_next is 0)
    next_occlusion: torch.Tensor | None = None


def _gather(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    return x[torch.arange(x.shape[0]), t]


def _masked_mean(per_item: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return (per_item * mask).sum() / mask.sum().clamp_min(1.0)


def _regression(pred: torch.Tensor, target: torch.Tensor, normalize: bool) -> torch.Tensor:
    """Per-item loss: MSE, or squared distance of L2-normalised vectors (= 2 - 2 cos, SPR)."""
    if normalize:
        return (F.normalize(pred, dim=-1) - F.normalize(target, dim=-1)).pow(2).sum(-1)
    return (pred - target).pow(2).mean(-1)


class JEPALoss(nn.Module):
    def __init__(self, cfg: LearnerConfig, feature_dim: int):
        super().__init__()
        self.predictor = Predictor(cfg.state_dim, cfg.max_range, feature_dim, cfg.predictor_hidden)
        self.source, self.normalize = cfg.aux_target, cfg.aux_normalize

    def forward(self, b: AuxBatch) -> torch.Tensor:
        pred = self.predictor(_gather(b.states, b.t), b.action)
        return _masked_mean(
            _regression(pred, b.next_target(self.source).detach(), self.normalize), b.has_next
        )

    def some_actions(
        self,
        states: torch.Tensor,
        actions: torch.Tensor,
        targets: torch.Tensor,
        lands: torch.Tensor,
    ) -> torch.Tensor:
        """eq. 9 for several moves per history (``full_backup``: the tables give each move's next
        view, so l_psi need not learn from the taken move alone): states [B, H], actions [B, M]
        flat moves, targets [B, M, D] their next views' features, lands [B, M] the moves that
        land on a view (stops and moves off the data region have no next view)."""
        b, m = actions.shape
        pred = self.predictor(states.repeat_interleave(m, dim=0), actions.reshape(-1))
        per = _regression(pred, targets.reshape(b * m, -1).detach(), self.normalize)
        return _masked_mean(per, lands.reshape(-1).float())


class ForwardModelLoss(nn.Module):
    def __init__(self, cfg: LearnerConfig, feature_dim: int):
        super().__init__()
        self.predictor = Predictor(
            cfg.state_dim, cfg.max_range, cfg.state_dim, cfg.predictor_hidden
        )
        self.normalize = cfg.aux_normalize

    def forward(self, b: AuxBatch) -> torch.Tensor:
        pred = self.predictor(_gather(b.states, b.t), b.action)
        target = _gather(b.target_states, b.t + 1).detach()
        return _masked_mean(_regression(pred, target, self.normalize), b.has_next)


class RewardModelLoss(nn.Module):
    def __init__(self, cfg: LearnerConfig, feature_dim: int):
        super().__init__()
        self.predictor = Predictor(cfg.state_dim, cfg.max_range, 1, cfg.predictor_hidden)

    def forward(self, b: AuxBatch) -> torch.Tensor:
        pred = self.predictor(_gather(b.states, b.t), b.action)[:, 0]
        return F.mse_loss(pred, b.reward)


class InverseModelLoss(nn.Module):
    def __init__(self, cfg: LearnerConfig, feature_dim: int):
        super().__init__()
        self.max_range = cfg.max_range
        self.net = nn.Sequential(
            nn.Linear(2 * cfg.state_dim, cfg.predictor_hidden),
            nn.ReLU(),
            nn.Linear(cfg.predictor_hidden, NUM_TYPES + cfg.max_range),
        )

    def forward(self, b: AuxBatch) -> torch.Tensor:
        logits = self.net(torch.cat([_gather(b.states, b.t), _gather(b.states, b.t + 1)], dim=-1))
        kind, rng = b.action // self.max_range, b.action % self.max_range
        per_item = F.cross_entropy(
            logits[:, :NUM_TYPES], kind, reduction='none'
        ) + F.cross_entropy(logits[:, NUM_TYPES:], rng, reduction='none')
        return _masked_mean(per_item, b.has_next)


class ContrastiveLoss(nn.Module):
    def __init__(self, cfg: LearnerConfig, feature_dim: int):
        super().__init__()
        self.project = nn.Sequential(
            nn.Linear(cfg.state_dim, cfg.predictor_hidden),
            nn.ReLU(),
            nn.Linear(cfg.predictor_hidden, 128),
        )
        self.temperature, self.drop = cfg.contrastive_temperature, cfg.contrastive_drop

    def forward(self, b: AuxBatch) -> torch.Tensor:
        def mask_features(features: torch.Tensor) -> torch.Tensor:
            return F.dropout(features, p=self.drop, training=True)

        anchor = F.normalize(self.project(_gather(b.states, b.t)), dim=-1)
        positive = F.normalize(self.project(_gather(b.reencode(mask_features), b.t)), dim=-1)
        logits = anchor @ positive.T / self.temperature
        return F.cross_entropy(logits, torch.arange(logits.shape[0]))


class PixelLoss(nn.Module):
    def __init__(self, cfg: LearnerConfig, feature_dim: int):
        super().__init__()
        self.out = 3 * cfg.thumbnail_size**2
        self.predictor = Predictor(cfg.state_dim, cfg.max_range, self.out, cfg.predictor_hidden)

    def forward(self, b: AuxBatch) -> torch.Tensor:
        pred = torch.sigmoid(self.predictor(_gather(b.states, b.t), b.action))
        target = b.next_target('thumbnail').reshape(pred.shape[0], -1).detach()
        return _masked_mean((pred - target).pow(2).mean(-1), b.has_next)


AUX_REGISTRY: dict[str, type[nn.Module]] = {
    'jepa': JEPALoss,
    'forward': ForwardModelLoss,
    'reward': RewardModelLoss,
    'inverse': InverseModelLoss,
    'contrastive': ContrastiveLoss,
    'pixel': PixelLoss,
}


class OcclusionLoss(nn.Module):
    def __init__(self, cfg: LearnerConfig):
        super().__init__()
        self.predictor = Predictor(
            cfg.state_dim, cfg.max_range, len(OCCLUSION_LEVELS), cfg.predictor_hidden
        )

    def forward(self, b: AuxBatch) -> torch.Tensor:
        logits = self.predictor(_gather(b.states, b.t), b.action)
        per_item = F.cross_entropy(logits, b.next_occlusion, reduction='none')
        return _masked_mean(per_item, b.has_next)


def build_occlusion_aux(cfg: LearnerConfig) -> OcclusionLoss | None:
    return OcclusionLoss(cfg) if cfg.occlusion_aux > 0 else None


def build_aux(cfg: LearnerConfig, feature_dim: int) -> nn.Module | None:
    if cfg.aux == 'none':
        return None
    return AUX_REGISTRY[cfg.aux](cfg, feature_dim)
