"""What a view's observation tells about the two things a stopping decision needs.

A policy beats "stop at once" only if it can tell, from what it observes at a view, whether the
classifier is right there (stop) or not (move on), and whether the target is occluded. This
fits one L2-regularised logistic regression per (observation input, question) on the views of
the *train* environments and reports its ROC AUC on the train views and on the views of the
*test* environments (0.5: no information; a train AUC far above the test AUC: what the input
says about the train environments does not transfer).

Inputs: the classifier's confidence, the cached image features (raw and scene-purified), their
L2 norm, and the target box. Questions: ``correct`` (the classifier's label is right at the
view) and ``partial`` (the target is partially occluded). Views: valid and localisable ones.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ludo_sim.aod.tables import ViewTables

INPUTS = ('confidence', 'raw', 'purified', 'raw-norm', 'bbox')
QUESTIONS = ('correct', 'partial')


@dataclass(frozen=True)
class ProbeRow:
    input: str
    question: str
    train_auc: float
    test_auc: float
    train_views: int
    test_views: int
    positive_share_test: float


def _views(tables: ViewTables) -> np.ndarray:
    return np.asarray(tables.valid, bool) & np.asarray(tables.localisable, bool)


def probe_inputs(tables: ViewTables, name: str) -> np.ndarray | None:
    """[views, d] float32 of one input over the probed views; None if the tables lack it."""
    m = _views(tables)
    if name == 'confidence':
        return np.asarray(tables.confidence, np.float32)[m][:, None]
    if name == 'bbox':
        return np.asarray(tables.bbox, np.float32)[m]
    source = tables.features_purified if name == 'purified' else tables.features
    if source is None:
        return None
    feats = np.asarray(source, np.float32)[m]
    return np.linalg.norm(feats, axis=1, keepdims=True) if name == 'raw-norm' else feats


def probe_targets(tables: ViewTables, question: str) -> np.ndarray:
    m = _views(tables)
    if question == 'correct':
        return tables.correct[m]
    return (np.asarray(tables.occlusion) > 0)[m]


def roc_auc(score: np.ndarray, label: np.ndarray) -> float:
    """Area under the ROC curve (ties share their mean rank); NaN if one class is absent."""
    label = np.asarray(label, bool)
    pos, n = int(label.sum()), label.size
    if pos in (0, n):
        return float('nan')
    order = np.argsort(score, kind='mergesort')
    ranks = np.empty(n)
    ranks[order] = np.arange(1, n + 1)
    sorted_score = np.asarray(score)[order]
    # average ranks over ties
    starts = np.flatnonzero(np.r_[True, sorted_score[1:] != sorted_score[:-1]])
    ends = np.r_[starts[1:], n]
    for a, b in zip(starts, ends):
        if b - a > 1:
            ranks[order[a:b]] = (a + 1 + b) / 2
    return float((ranks[label].sum() - pos * (pos + 1) / 2) / (pos * (n - pos)))


def fit_logistic(x: np.ndarray, y: np.ndarray, l2: float = 1e-3, iterations: int = 200) -> Any:
    """A standardised, L2-regularised logistic regression (L-BFGS); returns score(x)."""
    import torch

    mean, std = x.mean(0), x.std(0) + 1e-6
    inputs = torch.from_numpy((x - mean) / std)
    target = torch.from_numpy(np.asarray(y, np.float32))
    w = torch.zeros(x.shape[1], requires_grad=True)
    b = torch.zeros(1, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], max_iter=iterations, line_search_fn='strong_wolfe')

    def closure() -> torch.Tensor:
        opt.zero_grad()
        logits = inputs @ w + b
        loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, target)
        loss = loss + l2 * w.pow(2).sum()
        loss.backward()
        return loss

    opt.step(closure)
    w_, b_ = w.detach().numpy(), float(b.detach())

    def score(z: np.ndarray) -> np.ndarray:
        return ((z - mean) / std) @ w_ + b_

    return score


def run_probes(
    train: ViewTables,
    test: ViewTables,
    inputs: tuple[str, ...] = INPUTS,
    questions: tuple[str, ...] = QUESTIONS,
) -> list[ProbeRow]:
    """One row per (input, question) the tables can answer."""
    rows = []
    for name in inputs:
        xa, xb = probe_inputs(train, name), probe_inputs(test, name)
        if xa is None or xb is None:
            continue
        for question in questions:
            ya, yb = probe_targets(train, question), probe_targets(test, question)
            score = fit_logistic(xa, ya)
            rows.append(
                ProbeRow(
                    name,
                    question,
                    roc_auc(score(xa), ya),
                    roc_auc(score(xb), yb),
                    int(ya.size),
                    int(yb.size),
                    float(yb.mean()) if yb.size else float('nan'),
                )
            )
    return rows


def format_probes(rows: list[ProbeRow]) -> str:
    lines = [
        '| input | question | train AUC | test AUC | test views | test positives |',
        '|---|---|---|---|---|---|',
    ]
    for r in rows:
        lines.append(
            f'| {r.input} | {r.question} | {r.train_auc:.3f} | {r.test_auc:.3f} | '
            f'{r.test_views} | {r.positive_share_test:.3f} |'
        )
    return '\n'.join(lines)


def rows_to_json(rows: list[ProbeRow]) -> list[dict[str, Any]]:
    return [asdict(r) for r in rows]


# --------------------------------------------------------------------------- value estimates
@dataclass(frozen=True)
class ValueRow:
    """A Q-policy's first decision over one (part, start occlusion level), means over episodes:
    ``q_chosen`` the value it gives the action it takes and ``realised`` the return the episode
    then earns (the gap is its over-estimation); ``q_stop`` its value of stopping against
    ``true_stop``, what stopping there pays ((2 * right - 1) * D1); ``move_minus_stop`` how much
    more it values its best move than stopping; ``moved`` the share that did not stop."""

    part: str
    level: str
    episodes: int
    q_chosen: float
    realised: float
    q_stop: float
    true_stop: float
    move_minus_stop: float
    moved: float


def first_decision_values(
    policy: Any, tables: ViewTables, config: Any, part: str, episodes: int = 3000, seed: int = 0
) -> list[ValueRow]:
    """Roll out ``episodes`` evaluator episodes and read the policy's Q-values (``last_q``,
    [B, K] flat actions, as LearnedPolicy and SB3Policy keep them) at every episode's first
    decision; one row per start occlusion level."""
    from ludo_msgs_py.actions import ActionType, from_flat
    from ludo_policy.evaluate import evaluate
    from ludo_sim.annotations import OCCLUSION_LEVELS
    from ludo_sim.aod.reward import terminal_reward

    first: dict[tuple[int, int], tuple[np.ndarray, int]] = {}
    inner = policy.act

    def act(obs: dict[str, np.ndarray], ctx: Any) -> np.ndarray:
        actions = inner(obs, ctx)
        q = getattr(policy, 'last_q', None)
        if q is None:
            raise ValueError(f'policy {getattr(policy, "name", policy)!r} keeps no Q-values')
        for i in np.flatnonzero(np.asarray(ctx.t) == 0):
            # the first decision depends on the start view alone (memory reset): one per start
            first[(int(ctx.env_index[i]), int(ctx.view[i]))] = (q[i].copy(), int(actions[i]))
        return actions

    policy.act = act
    try:
        result = evaluate(policy, tables, config, episodes=episodes, seed=seed)
    finally:
        del policy.act  # back to the class's method
    rec = result.records
    keys = list(zip(rec.env_index.tolist(), rec.start_view.tolist()))
    q = np.stack([first[k][0] for k in keys]).astype(np.float64)
    chosen = np.array([first[k][1] for k in keys])
    is_stop = np.array(
        [from_flat(a, config.max_range)[0] is ActionType.STOP for a in range(q.shape[1])]
    )
    q_stop, q_move = q[:, is_stop].max(1), q[:, ~is_stop].max(1)
    right = tables.correct[rec.env_index, rec.start_view]
    stop_pays = terminal_reward(right.astype(np.float64), 1, 0, config.reward)  # eq. 3, a stop
    level = np.asarray(tables.occlusion)[rec.env_index, rec.start_view]
    rows = []
    for index, name in enumerate(OCCLUSION_LEVELS):
        m = level == index
        if not m.any():
            continue
        rows.append(
            ValueRow(
                part,
                name,
                int(m.sum()),
                float(q[m, chosen[m]].mean()),
                float(np.asarray(rec.returns)[m].mean()),
                float(q_stop[m].mean()),
                float(stop_pays[m].mean()),
                float((q_move - q_stop)[m].mean()),
                float((~is_stop[chosen[m]]).mean()),
            )
        )
    return rows


def format_values(rows: list[ValueRow]) -> str:
    lines = [
        '| part | start | episodes | Q of the action taken | return earned | Q(stop) | '
        'stop pays | best move - stop (Q) | moved |',
        '|---|---|---|---|---|---|---|---|---|',
    ]
    for r in rows:
        lines.append(
            f'| {r.part} | {r.level} | {r.episodes} | {r.q_chosen:.3f} | {r.realised:.3f} | '
            f'{r.q_stop:.3f} | {r.true_stop:.3f} | {r.move_minus_stop:+.3f} | {r.moved:.2f} |'
        )
    return '\n'.join(lines)
