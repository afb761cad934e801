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

What a history adds (``agreement_rows``): after one move, how often the classifier is right at
the view it lands on, by its confidence there, when its label agrees or disagrees with the
label at the view it left: information only a policy with memory can use (``label_input``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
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


def _features(tables: ViewTables, source: str) -> Any:
    """[N, V, D] cached features of ``source`` ('raw' or 'purified'); None if not cached."""
    return tables.features_purified if source == 'purified' else tables.features


def probe_inputs(tables: ViewTables, name: str) -> np.ndarray | None:
    """[views, d] float32 of one input over the probed views; None if the tables lack it."""
    m = _views(tables)
    if name == 'confidence':
        return np.asarray(tables.confidence, np.float32)[m][:, None]
    if name == 'bbox':
        return np.asarray(tables.bbox, np.float32)[m]
    source = _features(tables, 'purified' if name == 'purified' else 'raw')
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


def _markdown(head: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    """A markdown table: the header cells, the separator, one line per row of cells."""
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    lines += ['| ' + ' | '.join(cells) + ' |' for cells in rows]
    return '\n'.join(lines)


def format_probes(rows: list[ProbeRow]) -> str:
    head = ('input', 'question', 'train AUC', 'test AUC', 'test views', 'test positives')
    return _markdown(
        head,
        (
            (
                r.input,
                r.question,
                f'{r.train_auc:.3f}',
                f'{r.test_auc:.3f}',
                f'{r.test_views}',
                f'{r.positive_share_test:.3f}',
            )
            for r in rows
        ),
    )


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
    from ludo_msgs_py.actions import stop_mask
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
    is_stop = np.array(stop_mask(config.max_range))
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
    head = (
        'part',
        'start',
        'episodes',
        'Q of the action taken',
        'return earned',
        'Q(stop)',
        'stop pays',
        'best move - stop (Q)',
        'moved',
    )
    return _markdown(
        head,
        (
            (
                r.part,
                r.level,
                f'{r.episodes}',
                f'{r.q_chosen:.3f}',
                f'{r.realised:.3f}',
                f'{r.q_stop:.3f}',
                f'{r.true_stop:.3f}',
                f'{r.move_minus_stop:+.3f}',
                f'{r.moved:.2f}',
            )
            for r in rows
        ),
    )


# --------------------------------------------------------------------------- world model
@dataclass(frozen=True)
class WorldModelRow:
    """What a JEPA-family run's predictor l_psi knows about where a move leads, over one-step
    transitions (s_0 of a start view, every move to a valid, localisable view) of one part.

    ``cos_*``: mean cosine similarity to the next view's target features (the quantity eq. 9
    regresses, L2-normalised as ``aux_normalize``; all of them centred on the train views' mean
    normalised feature, so 0 is "as good as that mean") of l_psi(s_0, a) (``predicted``), of the
    current view's features (``copy``: "nothing changes") and of the train transitions' mean
    next features per action (``action_mean``: what a model that ignores the view can do).
    ``auc_*``: ROC AUC for "the classifier is right at the next view" of one logistic probe
    (fitted on train views' normalised target features) applied to the predicted, the current
    and the true next features (``actual``: what a perfect predictor would give).
    ``pick_*``: per start view, the share right at the move ranked first by that probe on the
    predicted (``predicted``) or true (``actual``) next features, against a uniformly random
    move (``random``) and staying (``stay``: right at the start view). ``own_*``: the cosines
    again over the first moves the run's greedy policy makes (l_psi is trained on the moves its
    policy takes, so these are the ones it has seen most). ``err_ratio``: l_psi's eq. 9 error
    (squared distance of the L2-normalised prediction to the L2-normalised next features, the
    loss it is trained on) over the error of copying the current view's features: < 1 means it
    predicts the next view better than "nothing changes"."""

    part: str
    level: str  # start views: 'all' or one occlusion level
    starts: int
    transitions: int
    cos_predicted: float
    cos_copy: float
    cos_action_mean: float
    auc_predicted: float
    auc_copy: float
    auc_actual: float
    pick_predicted: float
    pick_actual: float
    pick_random: float
    stay: float
    own_moves: float  # share of starts where the greedy policy's first action is a probed move
    own_cos_predicted: float  # centred cosines over those moves only
    own_cos_copy: float
    err_ratio: float = float('nan')


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-8)


def load_world_model(run_dir: Any, tables: ViewTables) -> tuple[Any, Any, Any]:
    """(config, online QNetwork, l_psi Predictor) of a run's last checkpoint (the encoder and
    the predictor that were trained together; ``policy.pt`` may be an earlier epoch), built for
    ``tables``' features as training built them."""
    from pathlib import Path

    import torch

    from ludo_policy.learners.agent import build_network
    from ludo_policy.learners.aux_losses import build_aux
    from ludo_policy.learners.config import LearnerConfig
    from ludo_policy.learners.loop import CHECKPOINT_FILE

    path = Path(run_dir) / CHECKPOINT_FILE
    if not path.is_file():
        raise FileNotFoundError(f'{path}: no checkpoint (a `ludo policy train` run directory?)')
    state = torch.load(path, map_location='cpu', weights_only=True)
    cfg = LearnerConfig.from_dict(dict(state['config']), source=str(path))
    if cfg.aux != 'jepa':
        raise ValueError(
            f'{run_dir}: method {cfg.method!r} has no feature predictor (aux {cfg.aux!r}); the '
            'world-model probe reads JEPA-family runs (wmpl, jepa, jepa-it, aod-jepa and variants)'
        )
    source = _features(tables, cfg.feature_source)
    if source is None:
        raise ValueError(f'the tables have no {cfg.feature_source} features')
    feature_dim = int(np.shape(source)[-1])  # as the training loop sizes both networks
    network, aux = build_network(cfg, feature_dim), build_aux(cfg, feature_dim)
    try:
        network.load_state_dict(state['online'])
        aux.load_state_dict(state['aux'])
    except RuntimeError as exc:
        raise ValueError(f'{path}: weights do not fit these tables\' features: {exc}') from None
    return cfg, network.eval(), aux.predictor.eval()


def _compare(
    pred: np.ndarray,
    true_next: np.ndarray,
    current_feats: np.ndarray,
    right_next: np.ndarray,
    real: np.ndarray,
    action_mean: np.ndarray,
    centred: Any,
    score: Any,
) -> dict[str, Any]:
    """Per transition [S, M]: eq. 9's error of l_psi's prediction and of copying the current
    view (unit vectors), the centred cosines of the prediction, the copy and the per-action
    mean to the true next view, and the "right here" probe's scores of each."""
    current = np.broadcast_to(current_feats[:, None], true_next.shape)
    true_centred = centred(true_next)
    cosines = {
        name: (centred(x) * true_centred).sum(-1)
        for name, x in (
            ('predicted', pred),
            ('copy', current),
            ('action_mean', np.broadcast_to(action_mean, true_next.shape)),
        )
    }
    scores = {
        name: score(x.reshape(-1, x.shape[-1])).reshape(real.shape)
        for name, x in (('predicted', pred), ('copy', current), ('actual', true_next))
    }
    return dict(
        err_pred=((pred - true_next) ** 2).sum(-1),
        err_copy=((current - true_next) ** 2).sum(-1),
        cosines=cosines,
        scores=scores,
        right_next=right_next,
        random_move=right_next.sum(1) / np.maximum(real.sum(1), 1),
    )


def _first_moves(
    scores: dict[str, np.ndarray],
    cosines: dict[str, np.ndarray],
    right_next: np.ndarray,
    real: np.ndarray,
    greedy: np.ndarray,
    moves: np.ndarray,
) -> dict[str, Any]:
    """Per start [S]: right at the move the probe scores highest (on the predicted and on the
    true next features), and the run's own greedy first move (where l_psi was trained most):
    whether it is a probed move and its cosines."""
    starts = np.arange(real.shape[0])
    first = {
        k: right_next[starts, np.where(real, scores[k], -np.inf).argmax(1)]
        for k in ('predicted', 'actual')
    }
    slot = np.searchsorted(moves, greedy).clip(0, moves.size - 1)
    own = (moves[slot] == greedy) & real[starts, slot]
    own_cos = {k: v[starts, slot] for k, v in cosines.items()}
    return dict(first=first, own=own, own_cos=own_cos)


def _level_rows(
    part: str,
    tables: ViewTables,
    env: np.ndarray,
    view: np.ndarray,
    real: np.ndarray,
    arrays: dict[str, Any],
) -> list[WorldModelRow]:
    """``world_model_rows``' rows of one part from its per-transition arrays: all start views,
    then each start occlusion level (a level without a probed move is left out)."""
    from ludo_sim.annotations import OCCLUSION_LEVELS

    cosines, scores, first = arrays['cosines'], arrays['scores'], arrays['first']
    right_next, random_move = arrays['right_next'], arrays['random_move']
    own, own_cos = arrays['own'], arrays['own_cos']
    err_pred, err_copy = arrays['err_pred'], arrays['err_copy']
    rows = []
    level = np.asarray(tables.occlusion)[env, view]
    groups = [('all', np.ones(env.size, bool))] + [
        (name, level == index) for index, name in enumerate(OCCLUSION_LEVELS)
    ]
    for name, starts in groups:
        has = starts & real.any(1)  # starts with at least one move to a probed view
        cell = real & starts[:, None]
        if not has.any():
            continue
        rows.append(
            WorldModelRow(
                part,
                name,
                int(starts.sum()),
                int(cell.sum()),
                *(float(cosines[k][cell].mean()) for k in ('predicted', 'copy', 'action_mean')),
                *(
                    roc_auc(scores[k][cell], right_next[cell])
                    for k in ('predicted', 'copy', 'actual')
                ),
                float(first['predicted'][has].mean()),
                float(first['actual'][has].mean()),
                float(random_move[has].mean()),
                float(tables.correct[env, view][starts].mean()),
                float(own[starts].mean()),
                *(
                    float(own_cos[k][starts & own].mean())
                    if (starts & own).any()
                    else float('nan')
                    for k in ('predicted', 'copy')
                ),
                float(err_pred[cell].mean() / max(err_copy[cell].mean(), 1e-12)),
            )
        )
    return rows


def world_model_rows(
    run_dir: Any,
    train: ViewTables,
    test: ViewTables,
    starts_per_part: int = 4000,
    seed: int = 0,
) -> list[WorldModelRow]:
    """Rows per part (train, test): all start views, then per start occlusion level;
    ``starts_per_part`` start views drawn per part."""
    import torch

    from ludo_msgs_py.actions import num_actions, stop_mask
    from ludo_policy.learners.agent import obs_tensors, observation_config_of
    from ludo_policy.learners.networks import DualBranchQ
    from ludo_policy.run_manifest import cache_differences
    from ludo_sim.aod.core import move_table
    from ludo_sim.aod.observation import Observer

    cfg, network, predictor = load_world_model(run_dir, train)
    differ = cache_differences(run_dir, (train.meta or {}).get('fingerprint'))
    if differ:
        raise ValueError(
            f'{run_dir}: trained on another cache (it differs in {", ".join(differ)})'
        )

    def target(tables: ViewTables) -> np.ndarray:
        source = _features(tables, cfg.aux_target)
        if source is None:
            raise ValueError(f'the tables have no {cfg.aux_target} features')
        return _unit(np.asarray(source, np.float32))  # [N, V, D]

    k = num_actions(cfg.max_range)
    moves = np.flatnonzero(~np.array(stop_mask(cfg.max_range)))
    # the "right at a view" probe, fitted on train views' normalised target features
    ok_train = _views(train)
    score = fit_logistic(target(train)[ok_train], train.correct[ok_train])
    # CNN features are all positive, so any two views' cosine is near 1: centre on the train
    # views' mean (normalised) feature first, so that 0 means "no better than that mean"
    centre = target(train)[ok_train].mean(0)

    def centred(x: np.ndarray) -> np.ndarray:
        return _unit(x - centre)

    rng = np.random.default_rng(seed)
    action_mean: np.ndarray | None = None
    rows = []
    for part, tables in (('train', train), ('test', test)):
        feats, ok = target(tables), _views(tables)
        env, view = np.nonzero(ok)
        pick = rng.choice(env.size, size=min(starts_per_part, env.size), replace=False)
        env, view = env[pick], view[pick]
        nxt = move_table(tables.grid, cfg.max_range)[view][:, moves]  # [S, M]; V: off the grid
        padded_ok = np.concatenate([ok, np.zeros((tables.num_envs, 1), bool)], axis=1)
        real = padded_ok[env[:, None], nxt]  # [S, M] the move reaches a valid, localisable view
        observer = Observer(tables, observation_config_of(cfg), k)
        obs = observer.observe(env, view, np.zeros_like(env), np.full_like(env, -1))
        with torch.no_grad():
            # [S, 1, H]: s_0, reset (a first view: no earlier view agrees with its label)
            states, q_type, q_range, _ = network(*obs_tensors(obs, np.zeros(env.size)))
            greedy = DualBranchQ.joint(q_type[:, 0], q_range[:, 0]).argmax(1).numpy()  # [S]
            s0 = states[:, 0].repeat_interleave(moves.size, 0)
            acts = torch.from_numpy(np.tile(moves, env.size))
            pred = _unit(predictor(s0, acts).numpy().reshape(env.size, moves.size, -1))
        safe = np.where(real, nxt, 0)
        true_next = feats[env[:, None], safe]  # [S, M, D]
        right_next = tables.correct[env[:, None], safe] & real
        if action_mean is None:  # from train transitions only
            w = real[..., None].astype(np.float32)
            action_mean = _unit((true_next * w).sum(0) / np.maximum(w.sum(0), 1.0))  # [M, D]
        arrays = _compare(
            pred, true_next, feats[env, view], right_next, real, action_mean, centred, score
        )
        arrays.update(
            _first_moves(arrays['scores'], arrays['cosines'], right_next, real, greedy, moves)
        )
        rows += _level_rows(part, tables, env, view, real, arrays)
    return rows


# confidence bins of agreement_rows (the last one closed at 1)
CONFIDENCE_BINS = (0.0, 0.5, 0.7, 0.9, 0.97, 1.0)


@dataclass(frozen=True)
class AgreementRow:
    part: str
    confidence: str  # the bin of the landing view's confidence, e.g. '0.50-0.70'
    moves: int  # (env, start view, move) triples landing on a view in the data region
    agree_share: float  # share whose two labels agree
    right_if_agree: float  # the classifier right at the landing view, labels agreeing
    right_if_disagree: float  # ... disagreeing (nan: none)


def agreement_rows(tables: ViewTables, part: str, max_range: int = 4) -> list[AgreementRow]:
    """Every move (of every range) from every localisable view of ``tables`` to a view in the
    data region, binned by the classifier's confidence at the view it lands on."""
    from ludo_msgs_py.actions import stop_mask
    from ludo_sim.aod.core import move_table

    moves = np.flatnonzero(~np.array(stop_mask(max_range)))
    env, view = np.nonzero(_views(tables))
    dest = move_table(tables.grid, max_range)[view][:, moves]  # [S, M]; V: off the grid
    valid = np.concatenate([tables.valid, np.zeros((tables.num_envs, 1), bool)], axis=1)
    lands = valid[env[:, None], dest]
    e, d = np.broadcast_to(env[:, None], dest.shape)[lands], dest[lands]
    s = np.broadcast_to(view[:, None], dest.shape)[lands]
    pred, conf = np.asarray(tables.predicted), np.asarray(tables.confidence)
    agree = pred[e, s] == pred[e, d]
    right, c = tables.correct[e, d], conf[e, d]
    rows = []
    for lo, hi in zip(CONFIDENCE_BINS[:-1], CONFIDENCE_BINS[1:]):
        inside = (c >= lo) & ((c < hi) | (hi == CONFIDENCE_BINS[-1]))
        a, n = inside & agree, inside & ~agree
        rows.append(
            AgreementRow(
                part,
                f'{lo:.2f}-{hi:.2f}',
                int(inside.sum()),
                float(a.sum() / max(int(inside.sum()), 1)),
                float(right[a].mean()) if a.any() else float('nan'),
                float(right[n].mean()) if n.any() else float('nan'),
            )
        )
    return rows


def format_agreement(rows: list[AgreementRow]) -> str:
    head = (
        'part',
        'confidence at the landing view',
        'moves',
        'labels agree',
        'right if they agree',
        'right if they disagree',
    )
    return _markdown(
        head,
        (
            (
                r.part,
                r.confidence,
                f'{r.moves}',
                f'{r.agree_share:.3f}',
                f'{r.right_if_agree:.3f}',
                f'{r.right_if_disagree:.3f}',
            )
            for r in rows
        ),
    )


def format_world_model(rows: list[WorldModelRow]) -> str:
    head = (
        'part',
        'start',
        'starts',
        'transitions',
        "error / copy's",
        'centred cos: predicted',
        'copy',
        'action mean',
        'AUC next right: predicted',
        'copy',
        'actual',
        'right after best move: predicted',
        'actual',
        'random move',
        'stay',
        'own first moves',
        'their centred cos: predicted',
        'copy',
    )
    numbers = (
        'err_ratio',
        'cos_predicted',
        'cos_copy',
        'cos_action_mean',
        'auc_predicted',
        'auc_copy',
        'auc_actual',
        'pick_predicted',
        'pick_actual',
        'pick_random',
        'stay',
        'own_moves',
        'own_cos_predicted',
        'own_cos_copy',
    )
    return _markdown(
        head,
        (
            (
                r.part,
                r.level,
                f'{r.starts}',
                f'{r.transitions}',
                *(f'{getattr(r, name):.3f}' for name in numbers),
            )
            for r in rows
        ),
    )
