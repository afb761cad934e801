"""The learners' networks, one ``nn.Module`` per role (paper Fig. 12 (a)).

- ``MemoryEncoder`` f_theta: per-step MLPs over (image features, bbox, azimuth, previous action),
  concatenated into g_t, fused by a GRU into the state s_t.
- ``DualBranchQ`` Q_phi: two dueling branches, action type (7) and action range (A); the joint
  value of (type, range) is the broadcast sum q_type + q_range, flattened type-major like
  ``ludo_msgs_py.actions.to_flat``.
- ``Predictor`` l_psi: a 3-layer MLP on (s_t, a_t) (world-model heads).
"""

from __future__ import annotations

import torch
from torch import nn

from ludo_msgs_py.actions import NUM_TYPES
from ludo_msgs_py.classes import NUM_CLASSES
from ludo_policy.learners.config import IMAGE_NORMS


def with_extra_inputs(
    features: torch.Tensor,
    confidence: torch.Tensor | None = None,
    predicted: torch.Tensor | None = None,
    agree: torch.Tensor | None = None,
) -> torch.Tensor:
    """Image features [..., D] with the columns MemoryEncoder reads after them: the classifier's
    confidence [...] (``confidence_input``), then the one-hot of its predicted class [...] and
    the number of earlier views of the episode that gave the same class [...] (``label_input``,
    ``earlier_same_label``); the one place their order is written."""
    parts = [features]
    if confidence is not None:
        parts.append(confidence.to(features.dtype)[..., None])
    if predicted is not None:
        if agree is None:
            raise ValueError('the predicted class goes with its agreement count (label_input)')
        parts.append(nn.functional.one_hot(predicted.long(), NUM_CLASSES).to(features.dtype))
        parts.append(agree.to(features.dtype)[..., None])
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)


def earlier_same_label(labels: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
    """How many earlier steps of each history gave the same predicted class as step t: labels
    [B, L] (one episode's labels per row, in step order; entries after t are not read) -> [B, L]
    counts at every step, or [B] at step ``t`` [B]. A label_input policy observes it: views
    that agree are far more often right than their confidence says (ludo_policy/README.md)."""
    length = labels.shape[1]
    same = labels[:, :, None] == labels[:, None, :]  # [B, step, earlier step]
    earlier = torch.ones(length, length, dtype=torch.bool).tril(-1)
    counts = (same & earlier).sum(-1)
    return counts if t is None else counts[torch.arange(labels.shape[0]), t]


class MemoryEncoder(nn.Module):
    """h_t = (o_1, a_1, ..., o_t) -> s_t.

    Inputs (T steps, batch first): features float [B, T, D], bbox float [B, T, 4], azimuth
    (sin, cos) float [B, T, 2], prev_action long [B, T] in 0..K (K = no previous action).
    With ``confidence_input`` the features carry one more column, D + 1: the classifier's
    confidence at the view, embedded on its own (the LayerNorm over image features would wash
    out a scalar appended to them). With ``label_input`` NUM_CLASSES + 1 more columns follow: the
    one-hot of the classifier's predicted class and how many earlier views agreed with it
    (``with_extra_inputs``), embedded on their own too.
    ``image_norm``: 'layer' LayerNorms the image features before their MLP; 'none' feeds them as
    they are (their norm kept; on the mini world the norm says nothing about whether the
    classifier is right, see the README's probe).
    Output: states [B, T, H] and the last GRU hidden state [1, B, H].
    """

    def __init__(
        self,
        feature_dim: int,
        num_actions: int,
        image_hidden: int = 256,
        small_hidden: int = 32,
        state_dim: int = 256,
        confidence_input: bool = False,
        image_norm: str = 'layer',
        label_input: bool = False,
        label_onehot: bool = True,
    ):
        super().__init__()
        self.feature_dim, self.num_actions, self.state_dim = feature_dim, num_actions, state_dim
        self.label_onehot = label_onehot
        if image_norm not in IMAGE_NORMS:
            raise ValueError(f'image_norm must be one of {IMAGE_NORMS}, got {image_norm!r}')
        norm = nn.LayerNorm(feature_dim) if image_norm == 'layer' else nn.Identity()
        self.image = nn.Sequential(norm, nn.Linear(feature_dim, image_hidden), nn.ReLU())
        self.bbox = nn.Sequential(nn.Linear(4, small_hidden), nn.ReLU())
        self.azimuth = nn.Sequential(nn.Linear(2, small_hidden), nn.ReLU())
        self.prev_action = nn.Embedding(num_actions + 1, small_hidden)
        self.confidence = (
            nn.Sequential(nn.Linear(1, small_hidden), nn.ReLU()) if confidence_input else None
        )
        self.label = (
            nn.Sequential(
                nn.Linear(NUM_CLASSES + 1 if label_onehot else 1, small_hidden), nn.ReLU()
            )
            if label_input
            else None
        )
        self.gru = nn.GRU(
            image_hidden + (3 + int(confidence_input) + int(label_input)) * small_hidden,
            state_dim,
            batch_first=True,
        )

    def step_features(
        self,
        features: torch.Tensor,
        bbox: torch.Tensor,
        azimuth: torch.Tensor,
        prev_action: torch.Tensor,
    ) -> torch.Tensor:
        """g_t [..., image_hidden + (3 + extra inputs) * small_hidden] of each step."""
        parts = [
            self.image(features[..., : self.feature_dim]),
            self.bbox(bbox),
            self.azimuth(azimuth),
            self.prev_action(prev_action),
        ]
        d = self.feature_dim
        if self.confidence is not None:
            parts.append(self.confidence(features[..., d : d + 1]))
            d += 1
        if self.label is not None:
            first = d if self.label_onehot else d + NUM_CLASSES  # the count is the last column
            parts.append(self.label(features[..., first : d + NUM_CLASSES + 1]))
        return torch.cat(parts, dim=-1)

    def forward(
        self,
        features: torch.Tensor,
        bbox: torch.Tensor,
        azimuth: torch.Tensor,
        prev_action: torch.Tensor,
        hidden: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        g = self.step_features(features, bbox, azimuth, prev_action)
        return self.gru(g, hidden)


class DuelingBranch(nn.Module):
    """s [B, H] -> q [B, n] = V(s) + A(s, .) - mean A(s, .)."""

    def __init__(self, state_dim: int, n: int, hidden: int):
        super().__init__()
        self.body = nn.Sequential(nn.Linear(state_dim, hidden), nn.ReLU())
        self.value = nn.Linear(hidden, 1)
        self.advantage = nn.Linear(hidden, n)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        z = self.body(s)
        adv = self.advantage(z)
        return self.value(z) + adv - adv.mean(dim=-1, keepdim=True)


class DualBranchQ(nn.Module):
    """s [B, H] -> (q_type [B, 7], q_range [B, A]); ``joint`` gives q [B, 7 * A]."""

    def __init__(self, state_dim: int, max_range: int, hidden: int = 256):
        super().__init__()
        self.max_range = max_range
        self.type_branch = DuelingBranch(state_dim, NUM_TYPES, hidden)
        self.range_branch = DuelingBranch(state_dim, max_range, hidden)

    def forward(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.type_branch(s), self.range_branch(s)

    @staticmethod
    def joint(q_type: torch.Tensor, q_range: torch.Tensor) -> torch.Tensor:
        """Broadcast sum, flattened type-major: q[..., type * A + range - 1]."""
        return (q_type.unsqueeze(-1) + q_range.unsqueeze(-2)).flatten(-2)


class JointQ(nn.Module):
    """s [B, H] -> (q [B, 7 * A], zeros [B, 1]): one dueling branch over the joint actions
    (``q_head='joint'``; not the paper's). The zero column keeps the dual-branch interface:
    ``DualBranchQ.joint(q, 0)`` is q, so every caller reads it unchanged. Unlike the additive
    dual-branch sum it can value a direction differently at each range."""

    def __init__(self, state_dim: int, max_range: int, hidden: int = 256):
        super().__init__()
        self.max_range = max_range
        self.branch = DuelingBranch(state_dim, NUM_TYPES * max_range, hidden)

    def forward(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        q = self.branch(s)
        return q, q.new_zeros(*q.shape[:-1], 1)


class Predictor(nn.Module):
    """l_psi(s_t, a_t): 3-layer MLP on [s_t, onehot(type), onehot(range)] -> [B, out_dim]."""

    def __init__(self, state_dim: int, max_range: int, out_dim: int, hidden: int = 512):
        super().__init__()
        self.max_range = max_range
        self.net = nn.Sequential(
            nn.Linear(state_dim + NUM_TYPES + max_range, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, out_dim),
        )

    def forward(self, s: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        kind = nn.functional.one_hot(action // self.max_range, NUM_TYPES).to(s.dtype)
        rng = nn.functional.one_hot(action % self.max_range, self.max_range).to(s.dtype)
        return self.net(torch.cat([s, kind, rng], dim=-1))


class QNetwork(nn.Module):
    """f_theta + Q_phi: what acts (and what the target network copies)."""

    def __init__(
        self,
        feature_dim: int,
        num_actions: int,
        max_range: int,
        image_hidden: int,
        small_hidden: int,
        state_dim: int,
        head_hidden: int,
        confidence_input: bool = False,
        image_norm: str = 'layer',
        q_head: str = 'dual-branch',
        label_input: bool = False,
        label_onehot: bool = True,
    ):
        super().__init__()
        self.encoder = MemoryEncoder(
            feature_dim,
            num_actions,
            image_hidden,
            small_hidden,
            state_dim,
            confidence_input,
            image_norm,
            label_input,
            label_onehot,
        )
        head = JointQ if q_head == 'joint' else DualBranchQ
        self.q = head(state_dim, max_range, head_hidden)

    def forward(self, features, bbox, azimuth, prev_action, hidden=None):
        """-> (states [B, T, H], q_type [B, T, 7], q_range [B, T, A], last hidden)."""
        states, last = self.encoder(features, bbox, azimuth, prev_action, hidden)
        q_type, q_range = self.q(states)
        return states, q_type, q_range, last
