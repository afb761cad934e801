"""The learners: networks, every variant's training loop,
auxiliary losses, checkpoints and resume."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from ludo_policy.evaluate import evaluate
from ludo_policy.learners.agent import LearnedPolicy, PolicyLoadError
from ludo_policy.learners.config import DEFAULT_METHOD, VARIANTS, LearnerConfig, make_config
from ludo_policy.learners.loop import FeatureBank, Learner, train
from ludo_policy.learners.networks import DualBranchQ, MemoryEncoder, Predictor
from ludo_policy.learners.replay import SequenceReplay, fill_with_random_episodes
from ludo_policy.oracle import OraclePolicy, solve
from ludo_sim.aod.core import Dynamics, EnvConfig
from ludo_sim.aod.tables import synthetic_tables
from ludo_sim.aod.testing import hand_tables, view
from ludo_sim.grid import GridSpec

GRID = GridSpec.regular(5, 5, 3)
TRAIN = synthetic_tables(GRID, 6, seed=0, feature_dim=16, purified=True)
TEST = synthetic_tables(GRID, 4, seed=1, feature_dim=16, purified=True)
THUMBS = np.random.default_rng(0).integers(
    0, 256, size=(6, GRID.num_views, 8, 8, 3), dtype=np.uint8
)


def smoke(method: str, **overrides) -> LearnerConfig:
    return make_config(method, 'smoke', seed=0, thumbnail_size=8, **overrides)


def test_dual_branch_sum_and_shapes():
    enc = MemoryEncoder(16, 28, 8, 4, 12)
    f, bb, az = torch.randn(3, 5, 16), torch.rand(3, 5, 4), torch.rand(3, 5, 2)
    prev = torch.randint(0, 29, (3, 5))
    states, last = enc(f, bb, az, prev)
    assert states.shape == (3, 5, 12) and last.shape == (1, 3, 12)
    head = DualBranchQ(12, 4, 8)
    q_type, q_range = head(states[:, -1])
    assert q_type.shape == (3, 7) and q_range.shape == (3, 4)
    q = DualBranchQ.joint(q_type, q_range)
    assert q.shape == (3, 28)
    for kind in range(7):
        for rng in range(4):  # flat = type * A + range - 1 (ludo_msgs_py.actions.to_flat)
            torch.testing.assert_close(q[:, kind * 4 + rng], q_type[:, kind] + q_range[:, rng])
    # the memory is causal: later steps do not change earlier states
    states2, _ = enc(f[:, :3], bb[:, :3], az[:, :3], prev[:, :3])
    torch.testing.assert_close(states2, states[:, :3])
    assert Predictor(12, 4, 16, 32)(states[:, 0], torch.tensor([0, 13, 27])).shape == (3, 16)


def test_image_norm_none_keeps_the_feature_norm_that_layer_norm_discards():
    """A LayerNorm'd encoder cannot see the features' scale, image_norm='none' can."""
    f, bb, az = torch.rand(2, 3, 16), torch.rand(2, 3, 4), torch.rand(2, 3, 2)
    prev = torch.randint(0, 29, (2, 3))
    for norm, sees_norm in (('layer', False), ('none', True)):
        torch.manual_seed(0)
        enc = MemoryEncoder(16, 28, 8, 4, 12, image_norm=norm)
        a, b = enc(f, bb, az, prev)[0], enc(3.0 * f, bb, az, prev)[0]
        assert (not torch.allclose(a, b, atol=1e-4)) == sees_norm, norm
    with pytest.raises(ValueError, match='image_norm'):
        smoke('map', image_norm='batch')


# One variant per switch runs in the fast suite (every auxiliary loss, both TD forms, the value
# fixes with the confidence, the full backup, Double DQN alone); the other variants are
# combinations of those switches and run with the slow tests.
FAST_VARIANTS = {
    'map',
    'mtl',
    'contrastive',
    'reward-model',
    'inverse-model',
    'forward-model',
    'predictive-coding',
    'jepa',
    'wmpl',
    'wmpl+value-fixes+conf',
    'mtl+value-fixes+conf',
    'wmpl+fb',
    'wmpl+double',
}
assert FAST_VARIANTS <= {*VARIANTS, 'wmpl+double'}, FAST_VARIANTS - {*VARIANTS, 'wmpl+double'}


@pytest.mark.parametrize(
    'variant',
    [
        v if v in FAST_VARIANTS else pytest.param(v, marks=pytest.mark.slow)
        for v in sorted(VARIANTS) + ['wmpl+double']
    ],
)
def test_every_variant_trains_evaluates_and_reloads(variant, tmp_path, caplog):
    cfg = smoke('wmpl', double=True) if variant == 'wmpl+double' else smoke(variant)
    run = train(
        cfg,
        TRAIN,
        TEST,
        tmp_path / variant,
        progress=False,
        thumbnails=THUMBS,
        log=lambda *a: None,
    )
    curves = (run / 'curves.csv').read_text().splitlines()
    assert len(curves) == 1 + cfg.epochs
    assert json.loads((run / 'config.json').read_text())['method'] == cfg.method
    assert (run / 'curves.png').stat().st_size > 0 and any((run / 'tb').iterdir())
    # TensorBoard gets finite scalars only (a switch that is off has NaN in curves.csv)
    assert not [r for r in caplog.records if 'NaN or Inf' in r.getMessage()]
    policy = LearnedPolicy.load(run)
    assert policy.config == cfg
    res = evaluate(policy, TEST, policy.env_config, episodes=30, seed=3)
    assert res.episodes == 30


def test_confidence_input_reaches_the_q_values(tmp_path):
    run = train(
        smoke('wmpl+conf'), TRAIN, TEST, tmp_path / 'run', progress=False, log=lambda *a: None
    )
    policy = LearnedPolicy.load(run)
    assert policy.observation.confidence
    obs = {
        'features': np.ones((2, 16), np.float32),
        'bbox': np.full((2, 4), 0.5, np.float32),
        'azimuth': np.zeros((2, 2), np.float32),
        'prev_action': np.array([28, 28]),
    }
    ctx = type('Ctx', (), {'t': np.zeros(2, dtype=np.int64), 'action_mask': None})()
    q = []
    for conf in (0.05, 0.95):
        policy.reset(2, 0)
        policy.act({**obs, 'confidence': np.full(2, conf, np.float32)}, ctx)
        q.append(policy.last_q.copy())
    assert not np.allclose(q[0], q[1])  # the network reads the confidence
    with pytest.raises(ValueError, match='confidence'):
        policy.act(obs, ctx)  # an observation without it is refused, not misread


def test_label_input_lets_the_memory_compare_views(tmp_path):
    cfg = smoke('wmpl+conf', label_input=True)
    run = train(cfg, TRAIN, TEST, tmp_path / 'run', progress=False, log=lambda *a: None)
    policy = LearnedPolicy.load(run)
    assert policy.config.label_input and policy.observation.predicted
    obs = {
        'features': np.ones((2, 16), np.float32),
        'bbox': np.full((2, 4), 0.5, np.float32),
        'azimuth': np.zeros((2, 2), np.float32),
        'prev_action': np.array([28, 28]),
        'confidence': np.full(2, 0.6, np.float32),
    }
    ctx = type('Ctx', (), {'t': np.zeros(2, dtype=np.int64), 'action_mask': None})()
    later = type('Ctx', (), {'t': np.ones(2, dtype=np.int64), 'action_mask': None})()
    # the same second view (class 3) after a first view that said 3 (agree) or 7 (disagree)
    policy.reset(2, 0)
    policy.act({**obs, 'predicted': np.array([3, 7])}, ctx)
    policy.act({**obs, 'prev_action': np.array([0, 0]), 'predicted': np.array([3, 3])}, later)
    assert not np.allclose(policy.last_q[0], policy.last_q[1])  # the history's labels count
    with pytest.raises(ValueError, match='predicted class'):
        policy.act(obs, ctx)  # an observation without the label is refused, not misread


def test_extra_inputs_follow_the_features_in_one_order():
    from ludo_policy.learners.networks import with_extra_inputs

    feats = torch.zeros(2, 3)
    cols = with_extra_inputs(
        feats, torch.tensor([0.25, 0.5]), torch.tensor([1, 9]), torch.tensor([0, 2])
    )
    assert cols.shape == (2, 3 + 1 + 10 + 1)
    assert cols[:, 3].tolist() == [0.25, 0.5]
    assert cols[0, 4:14].argmax().item() == 1 and cols[1, 4:14].argmax().item() == 9
    assert cols[:, 14].tolist() == [0.0, 2.0]
    assert with_extra_inputs(feats) is feats
    with pytest.raises(ValueError, match='agreement'):
        with_extra_inputs(feats, predicted=torch.tensor([1, 9]))


def test_agreement_counts_the_earlier_views_with_the_same_label():
    from ludo_policy.learners.networks import earlier_same_label

    labels = torch.tensor([[3, 3, 7, 3, 5], [1, 2, 2, 2, -1]])
    assert earlier_same_label(labels).tolist() == [[0, 1, 0, 2, 0], [0, 0, 1, 2, 0]]
    assert earlier_same_label(labels, torch.tensor([3, 1])).tolist() == [2, 0]


def test_label_input_trains_with_full_backups_and_acts_like_its_evaluation(tmp_path):
    # the default learner with the label: the loop's acting, its full-backup targets and the
    # evaluator's policy count agreement the same way (the epoch evaluation runs the policy)
    cfg = smoke(DEFAULT_METHOD, label_input=True)
    run = train(cfg, TRAIN, TEST, tmp_path / 'run', progress=False, log=lambda *a: None)
    policy = LearnedPolicy.load(run)
    res = evaluate(policy, TEST, policy.env_config, episodes=30, seed=3)
    assert res.episodes == 30 and policy.labels is not None


# the full backup (wmpl+fb) learns it in far fewer episodes; its hold-out and stop bias need
# more than the one environment, its purified features are not in the hand tables
FULL_BACKUP_MDP = dict(
    episodes_per_epoch=200,
    epochs=3,
    eps_decay_episodes=200.0,
    val_fraction=0.0,
    calibrate_stop=False,
    aux='none',
    feature_source='raw',
)


@pytest.mark.parametrize(
    'method, settings',
    [
        # map learns from sampled transitions only: 40-120 s to converge on 2 shared cores (the
        # fast suite's largest item by far), so it runs with the slow tests; wmpl+fb, the default
        # learner, converges in seconds and stays in the fast suite
        pytest.param('map', {}, marks=pytest.mark.slow),
        ('wmpl+fb', FULL_BACKUP_MDP),
        # the same learner without the table histories (table_ratio): with the slow tests
        pytest.param('wmpl+fb', {**FULL_BACKUP_MDP, 'table_ratio': 0.0}, marks=pytest.mark.slow),
    ],
    ids=['map', 'wmpl+fb', 'wmpl+fb-no-table-histories'],
)
def test_learner_finds_the_optimal_policy_of_a_small_mdp(tmp_path, method, settings):
    # one environment: the target is recognised only from view (2, 2, 1); every start sees a
    # different azimuth, so the optimal policy (fly there, then stop) is
    # learnable from the observation
    target = view(2, 2, 1)
    tables = hand_tables(1, correct_views={0: [target]}, feature_dim=4)
    budget = dict(
        epochs=6,
        episodes_per_epoch=500,
        eval_episodes=200,
        learning_starts=200,
        buffer_size=5000,
        batch_size=64,
        lr=1e-3,
        eps_decay_episodes=600.0,
        updates_per_step=0.5,
        t_max=3,
        target_update_episodes=50,
        state_dim=64,
        head_hidden=64,
        image_hidden=32,
    )
    cfg = make_config(method, 'smoke', seed=1, **{**budget, **settings})
    run = train(cfg, tables, tables, tmp_path / 'mdp', progress=False, log=lambda *a: None)
    env_cfg = EnvConfig(t_max=3)
    learned = evaluate(LearnedPolicy.load(run), tables, env_cfg, episodes=400, seed=9).summary()
    oracle = evaluate(
        OraclePolicy(solve(Dynamics(tables, env_cfg))), tables, env_cfg, episodes=400, seed=9
    ).summary()
    assert oracle['recognition_rate'] == 1.0
    assert learned['recognition_rate'] >= 0.95 and learned['out_of_bounds'] == 0
    assert learned['return'] >= oracle['return'] - 0.03


def _fixed_batch(cfg: LearnerConfig, n: int = 64):
    """A replay filled by random episodes on TRAIN, and one batch drawn from it."""
    replay = fill_with_random_episodes(
        SequenceReplay(2000, cfg.t_max, prioritized=False), TRAIN, 400, seed=0
    )
    return replay.sample(n, np.random.default_rng(0))


@pytest.mark.parametrize(
    'aux', ['jepa', 'forward', 'reward', 'inverse', 'contrastive', 'pixel', 'occlusion']
)
def test_each_auxiliary_loss_decreases_on_fixed_data(aux):
    # 'occlusion': occlusion_aux's head fits the next view's annotated occlusion level
    occlusion = aux == 'occlusion'
    cfg = smoke('map', lr=3e-3, **(dict(occlusion_aux=1.0) if occlusion else dict(aux=aux)))
    torch.manual_seed(0)
    learner = Learner(cfg, 16)
    bank = FeatureBank(TRAIN, THUMBS)
    batch = _fixed_batch(cfg)

    def step() -> float:
        losses = learner.update(batch, bank)[0]
        return losses.occlusion if occlusion else losses.aux

    first = step()
    for _ in range(60):
        last = step()
    assert last < 0.7 * first, (aux, first, last)


def test_occlusion_aux_is_off_by_default_and_leaves_the_inputs_alone():
    """Off (the default) there is no occlusion head and no loss; on, the policy's inputs are
    the same (the labels are a training target only)."""
    batch, bank = _fixed_batch(smoke('map')), FeatureBank(TRAIN, THUMBS)
    on, off = Learner(smoke('map', occlusion_aux=1.0), 16), Learner(smoke('map'), 16)
    assert off.occlusion is None and np.isnan(off.update(batch, bank)[0].occlusion)
    assert on.occlusion is not None and on.online.encoder.feature_dim == 16
    assert off.online.encoder.feature_dim == 16
    with pytest.raises(ValueError, match='occlusion_aux'):
        smoke('map', occlusion_aux=-1.0)


def test_reloaded_checkpoint_acts_exactly_like_the_saved_policy(tmp_path):
    run = train(smoke('wmpl'), TRAIN, TEST, tmp_path / 'run', progress=False, log=lambda *a: None)
    a = LearnedPolicy.load(run / 'last_policy.pt')
    b = LearnedPolicy.load(run / 'last_policy.pt')
    ra = evaluate(a, TEST, a.env_config, episodes=80, seed=4).records
    rb = evaluate(b, TEST, b.env_config, episodes=80, seed=4).records
    np.testing.assert_array_equal(ra.actions, rb.actions)
    # and acting through a fresh network object built from the file gives the same Q-values
    obs = {
        'features': np.ones((2, 16), np.float32),
        'bbox': np.full((2, 4), 0.5, np.float32),
        'azimuth': np.zeros((2, 2), np.float32),
        'prev_action': np.array([28, 3]),
    }
    ctx = type('Ctx', (), {'t': np.zeros(2, dtype=np.int64), 'action_mask': None})()
    a.reset(2, 0)
    b.reset(2, 0)
    a.act(obs, ctx)
    b.act(obs, ctx)
    np.testing.assert_array_equal(a.last_q, b.last_q)


# the second case also carries episode returns (mixed Monte-Carlo) across the interruption;
# three training runs each (8-35 s on 2 shared cores): the plain case and the weight average
# stay in the fast suite, the other options' cases run with the slow tests
_SLOW = pytest.mark.slow


@pytest.mark.parametrize(
    'overrides',
    [
        {},
        pytest.param({'mc_mix': 0.5, 'stop_counterfactuals': True}, marks=_SLOW),
        pytest.param({'occlusion_aux': 1.0}, marks=_SLOW),
        {'weight_average': 3},  # the running mean spans the interruption
        pytest.param({'full_backup': True, 'table_ratio': 0.5}, marks=_SLOW),  # run's RNG
    ],
    ids=['wmpl', 'wmpl+mc', 'wmpl+occlusion', 'wmpl+average', 'wmpl+table-histories'],
)
def test_resume_continues_bit_for_bit(tmp_path, overrides):
    cfg = smoke('wmpl', epochs=3, **overrides)
    full = train(cfg, TRAIN, TEST, tmp_path / 'full', progress=False, log=lambda *a: None)
    part = train(
        cfg,
        TRAIN,
        TEST,
        tmp_path / 'part',
        progress=False,
        stop_after_epochs=1,
        log=lambda *a: None,
    )
    with pytest.raises(FileExistsError):
        train(cfg, TRAIN, TEST, part, progress=False, log=lambda *a: None)
    train(cfg, TRAIN, TEST, part, resume=True, progress=False, log=lambda *a: None)
    sa = torch.load(full / 'checkpoint.pt', weights_only=True)
    sb = torch.load(part / 'checkpoint.pt', weights_only=True)
    for part_name in ('online', 'average'):
        for name, tensor in sa[part_name].items():
            torch.testing.assert_close(sb[part_name][name], tensor, rtol=0, atol=0, msg=name)
    assert bool(sa['average']) == bool(overrides.get('weight_average'))
    drop = ('seconds', 'updates_per_s', 'steps_per_s')
    strip = [{k: v for k, v in row.items() if k not in drop} for row in json.loads(sa['curves'])]
    assert strip == [
        {k: v for k, v in row.items() if k not in drop} for row in json.loads(sb['curves'])
    ]


def test_policy_refuses_tables_of_another_backbone(tmp_path):
    train_fp = dict(
        TRAIN.meta,
        fingerprint={'backbone': {'name': 'trunk', 'sha256': 'aaa'}, 'purifier': {'name': 'mask'}},
    )
    tables = synthetic_tables(GRID, 6, seed=0, feature_dim=16, purified=True)
    tables.meta = train_fp
    run = train(smoke('map'), tables, None, tmp_path / 'r', progress=False, log=lambda *a: None)
    policy = LearnedPolicy.load(run)
    other = synthetic_tables(GRID, 4, seed=1, feature_dim=16, purified=True)
    other.meta = dict(
        other.meta,
        fingerprint={
            'backbone': {'name': 'resnet50', 'sha256': 'bbb'},
            'purifier': {'name': 'mask'},
        },
    )
    with pytest.raises(PolicyLoadError, match='backbone'):
        policy.check_tables(other)
    moved = synthetic_tables(GRID, 4, seed=1, feature_dim=16, purified=True)
    moved.meta = dict(
        moved.meta,
        fingerprint={
            'backbone': {'name': 'trunk', 'sha256': 'aaa', 'path': '/elsewhere'},
            'purifier': {'name': 'mask'},
        },
    )
    policy.check_tables(moved)  # same content, another location: fine
    (tmp_path / 'junk.pt').write_bytes(b'not a checkpoint')
    with pytest.raises(PolicyLoadError, match='junk.pt'):
        LearnedPolicy.load(tmp_path / 'junk.pt')


def test_regularisers_are_off_by_default_and_named_when_out_of_range():
    """feature_dropout / weight_decay are not in the paper: off in every named config."""
    for c in ('paper', 'quick'):
        cfgs = [make_config(m, c) for m in VARIANTS]
        assert all(cfg.feature_dropout == 0 and cfg.weight_decay == 0 for cfg in cfgs)
    for field, value in (
        ('feature_dropout', 1.0),
        ('feature_dropout', -0.1),
        ('weight_decay', -1),
    ):
        with pytest.raises(ValueError, match=field):
            smoke('map', **{field: value})
    bank = FeatureBank(TRAIN, THUMBS)
    batch = _fixed_batch(smoke('map'))
    losses = {}
    for drop in (0.0, 0.9):
        torch.manual_seed(0)
        learner = Learner(smoke('map', feature_dropout=drop, weight_decay=0.1 * (drop > 0)), 16)
        assert isinstance(learner.optimizer, torch.optim.AdamW) == (drop > 0)
        losses[drop] = learner.update(batch, bank)[0].rl
    assert losses[0.0] != losses[0.9]  # dropout reached the online network's inputs


def test_validation_split_is_seeded_disjoint_and_leaves_something_to_fit():
    from ludo_policy.learners.loop import validation_split

    fit, val = validation_split(120, 0.2, seed=3)
    assert len(val) == 24 and len(fit) == 96
    assert sorted(set(fit) | set(val)) == list(range(120)) and not set(fit) & set(val)
    assert np.array_equal(val, validation_split(120, 0.2, seed=3)[1])
    assert not np.array_equal(val, validation_split(120, 0.2, seed=4)[1])
    assert validation_split(6, 0.0, 0)[1].size == 0
    assert validation_split(2, 0.9, 0)[0].size == 1  # never all held out
    with pytest.raises(ValueError, match='val_fraction'):
        smoke('map', val_fraction=1.0)


def test_fit_envs_keeps_nested_subsets_apart_from_the_held_out_ones():
    """fit_envs (data-scaling studies): the smaller fitted set lies inside the larger one, the
    held-out set does not move, and a limit above the count keeps everything."""
    from ludo_policy.learners.loop import validation_split

    full_fit, val = validation_split(120, 0.2, seed=3)
    fit30, val30 = validation_split(120, 0.2, seed=3, fit_limit=30)
    fit60, _ = validation_split(120, 0.2, seed=3, fit_limit=60)
    assert len(fit30) == 30 and len(fit60) == 60 and np.array_equal(val30, val)
    assert set(fit30) <= set(fit60) <= set(full_fit)
    assert np.array_equal(validation_split(120, 0.0, 3, fit_limit=500)[0], np.arange(120))
    with pytest.raises(ValueError, match='fit_envs'):
        smoke('map', fit_envs=-1)


def test_fit_envs_trains_on_the_chosen_environments_only(tmp_path):
    cfg = smoke('map', fit_envs=2)
    run = train(cfg, TRAIN, TEST, tmp_path / 'run', progress=False, log=lambda *a: None)
    manifest = json.loads((run / 'manifest.json').read_text())
    assert manifest['train_envs'] == 2 and manifest['val_envs'] == []
    state = torch.load(run / 'checkpoint.pt', weights_only=True)
    size = int(state['replay']['size'])
    assert set(np.unique(state['replay']['env'].numpy()[:size]).tolist()) <= {0, 1}


def test_held_out_environments_select_the_policy_and_are_never_fitted(tmp_path):
    """val_fraction > 0: the episodes the learner collects start only in the fitted environments,
    the held-out ones are evaluated each epoch (val_* curves) and pick policy.pt."""
    from ludo_policy.learners.loop import validation_split

    cfg = smoke('predictive-coding', val_fraction=0.34)  # thumbnails follow the split too
    run = train(
        cfg, TRAIN, TEST, tmp_path / 'run', progress=False, thumbnails=THUMBS, log=lambda *a: None
    )
    fit, val = validation_split(TRAIN.num_envs, 0.34, cfg.seed)
    manifest = json.loads((run / 'manifest.json').read_text())
    assert manifest['val_envs'] == [TRAIN.env_names[i] for i in val] and len(val) == 2
    assert manifest['train_envs'] == len(fit)
    state = torch.load(run / 'checkpoint.pt', weights_only=True)
    size = int(state['replay']['size'])
    stored_envs = np.unique(state['replay']['env'].numpy()[:size])
    assert stored_envs.tolist() == list(range(len(fit)))  # indices of the fitted subset only
    rows = list(csv.DictReader((run / 'curves.csv').open()))
    assert rows and all(
        r['val_strict_return'] != '' and r['test_strict_return'] != '' for r in rows
    )
    best = max(range(len(rows)), key=lambda i: float(rows[i]['val_strict_return']))
    payload = torch.load(run / 'policy.pt', weights_only=True)
    extra = json.loads(payload['extra'])
    assert extra['selected_by'] == 'val strict return' and extra['epoch'] == best + 1


def test_resume_refuses_another_cache_and_accepts_a_moved_one(tmp_path):
    """A rebuilt cache (another classifier) changes rewards and inputs: --resume refuses it,
    naming what differs; the same cache at another path resumes."""

    def tables_with(classifier_sha: str, path: str):
        tables = synthetic_tables(GRID, 6, seed=0, feature_dim=16, purified=True)
        fp = {'classifier': {'sha256': classifier_sha, 'path': path}, 'purifier': {'name': 'm'}}
        tables.meta = dict(tables.meta, fingerprint=fp)
        return tables

    cfg = smoke('map', epochs=2)
    quiet = dict(progress=False, log=lambda *a: None)
    run = train(cfg, tables_with('aaa', '/a'), None, tmp_path / 'r', stop_after_epochs=1, **quiet)
    with pytest.raises(ValueError, match=r'another cache.*classifier\.sha256'):
        train(cfg, tables_with('bbb', '/a'), None, run, resume=True, **quiet)
    train(cfg, tables_with('aaa', '/moved'), None, run, resume=True, **quiet)
    assert len(json.loads(torch.load(run / 'checkpoint.pt', weights_only=True)['curves'])) == 2


def test_stop_counterfactuals_are_the_stop_at_the_view_a_move_left():
    """stop_counterfactuals: for each move a_t, (h_t, stop, +-D1 by the classifier at v_t,
    done); a stop taken adds nothing."""
    from ludo_policy.learners.loop import stop_counterfactuals

    dyn = Dynamics(TRAIN, EnvConfig())
    envs = np.array([0, 1, 2])
    views = np.array([[5, 6, 7, 7, 7], [9, 9, 9, 9, 9], [3, 4, 4, 4, 4]])
    north, stop = 0 * 4 + 1, 6 * 4 + 2  # north range 2, stop range 3
    actions = np.array([[north, north, -1, -1], [stop, -1, -1, -1], [north, -1, -1, -1]])
    t = np.array([1, 0, 0])
    env, cf_views, cf_actions, cf_t, reward, done = stop_counterfactuals(
        dyn, envs, views, actions, t
    )
    assert env.tolist() == [0, 2] and cf_t.tolist() == [1, 0] and done.all()
    assert cf_views.tolist() == [[5, 6, 6, 6, 6], [3, 3, 3, 3, 3]]  # stays at v_t
    assert cf_actions.tolist() == [[north, 24, -1, -1], [24, -1, -1, -1]]
    expected = [0.5 if dyn.recognisable[e, v] else -0.5 for e, v in ((0, 6), (2, 3))]
    assert reward.tolist() == pytest.approx(expected)


def test_stop_counterfactuals_fill_the_replay_with_stops_at_visited_views(tmp_path):
    cfg = smoke('map', stop_counterfactuals=True)
    run = train(cfg, TRAIN, TEST, tmp_path / 'run', progress=False, log=lambda *a: None)
    state = torch.load(run / 'checkpoint.pt', weights_only=True)
    r = state['replay']
    size = int(r['size'])
    acts, t = r['actions'].numpy()[:size], r['t'].numpy()[:size]
    taken = acts[np.arange(size), t]
    is_stop = taken // cfg.max_range == 6
    # greedy/random moves each bring one stop beside them: far more stops than 1 in 7
    assert is_stop.mean() > 0.4 and r['done'].numpy()[:size][is_stop].all()


def test_slot_returns_are_the_discounted_returns_each_step_earned():
    from ludo_policy.learners.replay import SlotHistories

    slots = SlotHistories(2, 4, np.zeros(2, dtype=np.int64))
    replay = SequenceReplay(100, 4)
    rows = np.arange(2)
    views, acts = np.zeros((2, 5), dtype=np.int64), np.zeros((2, 4), dtype=np.int64)
    # slot 0: three steps, rewards -0.1, -0.1, +0.5 (ends); slot 1: still flying after three
    for step, reward in enumerate([(-0.1, -0.1), (-0.1, -0.2), (0.5, -0.1)]):
        t = np.full(2, step)
        r = np.asarray(reward, dtype=np.float32)
        done = np.array([step == 2, False])
        slots.note(t, replay.add(rows, views, acts, t, r, done), r)
    assert replay.ret_known[:6].tolist() == [False, False, False, False, True, False]
    replay.set_returns(*slots.returns(np.array([0]), np.array([2]), gamma=0.9))
    expected = [-0.1 + 0.9 * (-0.1 + 0.9 * 0.5), -0.1 + 0.9 * 0.5, 0.5]
    np.testing.assert_allclose(replay.ret[[0, 2, 4]], expected, rtol=1e-6)
    assert replay.ret_known[:6].tolist() == [True, False, True, False, True, False]


def test_returns_never_land_on_rows_overwritten_since():
    replay = SequenceReplay(4, 2)

    def add_one(reward: float) -> np.ndarray:
        one = np.zeros(1, dtype=np.int64)
        views, acts = np.zeros((1, 3), dtype=np.int64), np.zeros((1, 2), dtype=np.int64)
        return replay.add(one, views, acts, one, np.full(1, reward, np.float32), np.zeros(1, bool))

    old = add_one(0.0)
    for _ in range(4):  # wraps: the first row's slot now holds a newer row
        add_one(1.0)
    replay.set_returns(old, np.array([7.0]))
    assert not replay.ret_known.any() and 7.0 not in replay.ret


def test_mixed_monte_carlo_rows_carry_their_episode_returns(tmp_path):
    cfg = smoke('wmpl', mc_mix=0.5, stop_counterfactuals=True, epochs=2)
    full = train(cfg, TRAIN, TEST, tmp_path / 'full', progress=False, log=lambda *a: None)
    state = torch.load(full / 'checkpoint.pt', weights_only=True)
    r = {k: (v.numpy() if torch.is_tensor(v) else v) for k, v in state['replay'].items()}
    size = int(r['size'])
    known, done = r['ret_known'][:size], r['done'][:size]
    assert known.mean() > 0.8 and (known | ~done).all()  # all but the episodes still flying
    np.testing.assert_array_equal(r['ret'][:size][done], r['reward'][:size][done])
    # a finished episode's first step: G_0 = R_0 + gamma G_1, G_1 the return of one of the rows
    # continuing that history (same environment, v_0, a_0, v_1; several episodes may share it)
    env, views, acts, t = r['env'][:size], r['views'][:size], r['actions'][:size], r['t'][:size]
    follows: dict[tuple, list[float]] = {}
    for k in np.flatnonzero(known & (t == 1)):
        key = (int(env[k]), int(views[k, 0]), int(views[k, 1]), int(acts[k, 0]))
        follows.setdefault(key, []).append(float(r['ret'][k]))
    first = np.flatnonzero(known & ~done & (t == 0))
    checked = 0
    for k in first:
        key = (int(env[k]), int(views[k, 0]), int(views[k, 1]), int(acts[k, 0]))
        if key in follows:
            candidates = r['reward'][k] + cfg.gamma * np.asarray(follows[key])
            assert np.isclose(candidates, r['ret'][k], atol=1e-5).any(), (k, r['ret'][k])
            checked += 1
    assert checked > 0.5 * first.size > 0


def test_mc_mix_out_of_range_is_named():
    with pytest.raises(ValueError, match='mc_mix'):
        smoke('map', mc_mix=1.5)


@pytest.mark.parametrize('double', [False, True])
def test_full_backup_targets_are_the_tables_backup_through_the_target_network(double):
    """Every action's target is its terminal reward where it ends the episode, else its step
    reward + gamma * the target network's (masked) value of the history extended by that move,
    computed here by re-running the target encoder over the whole extended history."""
    from ludo_policy.learners.loop import TableBackup
    from ludo_policy.oracle import Backup

    cfg = smoke('wmpl+fb', t_max=3, double=double)
    torch.manual_seed(0)
    learner = Learner(cfg, 16, TableBackup(TRAIN, cfg))
    with torch.no_grad():  # a target network unlike the online one, so Double DQN matters
        for p in learner.target.parameters():
            p.add_(0.3 * torch.randn_like(p))
    bank = FeatureBank(TRAIN)
    batch = _fixed_batch(cfg, 64)
    env, views = torch.from_numpy(batch.env), torch.from_numpy(batch.views)
    actions, t = torch.from_numpy(batch.actions), torch.from_numpy(batch.t)
    inputs = learner.inputs(bank, env, views, actions)
    with torch.no_grad():
        states = learner.online(*inputs)[0]
        t_states = learner.target(*inputs)[0]
        y, fit, _ = learner.full_backup_targets(bank, env, views, t, states, t_states)
    dyn = Dynamics(TRAIN, EnvConfig(t_max=3))
    backup = Backup.of(dyn)
    assert set(t.tolist()) == {0, 1, 2}  # first, middle and last decisions are all checked
    for i in range(64):
        e, ti, here = int(env[i]), int(t[i]), int(views[i, t[i]])
        for a in range(learner.k):
            if backup.ends[e, here, a] or ti + 1 >= cfg.t_max:
                expected = backup.final[e, here, a]
            else:
                ext_views = torch.cat(
                    [views[i, : ti + 1], torch.from_numpy(backup.dest[here, a : a + 1])]
                )
                ext_actions = torch.cat([actions[i, :ti], torch.tensor([a])])
                ext = learner.inputs(bank, env[i : i + 1], ext_views[None], ext_actions[None])
                with torch.no_grad():
                    q_t = DualBranchQ.joint(*learner.target(*ext)[1:3])[0, -1]
                    q_o = DualBranchQ.joint(*learner.online(*ext)[1:3])[0, -1]
                ok = torch.from_numpy(backup.can[e, backup.dest[here, a]])
                pick = q_o if double else q_t
                nxt = q_t[pick.masked_fill(~ok, -torch.inf).argmax()]
                expected = backup.ongoing[a] + cfg.gamma * float(nxt)
            assert float(y[i, a]) == pytest.approx(float(expected), abs=1e-5), (i, a)
            assert bool(fit[i, a]) == bool(backup.can[e, here, a])  # mask_moves: in-region only


def test_stop_bias_is_chosen_on_held_out_environments_saved_and_acted_on(tmp_path):
    from ludo_policy.learners.config import STOP_BIAS_GRID

    run = train(smoke('wmpl+fb'), TRAIN, TEST, tmp_path / 'run', progress=False, log=print)
    rows = list(csv.DictReader((run / 'curves.csv').open()))
    assert all(float(r['stop_bias']) in STOP_BIAS_GRID for r in rows)
    policy = LearnedPolicy.load(run)
    assert policy.stop_bias in [float(r['stop_bias']) for r in rows]
    # a large enough bias makes every first decision a stop; none leaves the data region
    res = evaluate(policy, TEST, policy.env_config, episodes=60, seed=1).summary()
    assert res['out_of_bounds'] == 0  # mask_moves
    policy.stop_bias = 100.0
    assert (
        evaluate(policy, TEST, policy.env_config, episodes=60, seed=1).summary()['distance'] == 0.0
    )
    with pytest.raises(ValueError, match='calibrate_stop'):
        smoke('wmpl+fb', val_fraction=0.0)


def test_joint_q_head_reads_through_the_dual_branch_interface_and_trains(tmp_path):
    from ludo_policy.learners.networks import JointQ

    head = JointQ(12, 4, 8)
    s = torch.randn(3, 12)
    q, zero = head(s)
    assert q.shape == (3, 28) and not zero.any()
    torch.testing.assert_close(DualBranchQ.joint(q, zero), q)  # callers read it unchanged
    run = train(
        smoke('wmpl+fb', q_head='joint'),
        TRAIN,
        TEST,
        tmp_path / 'j',
        progress=False,
        log=lambda *a: None,
    )
    policy = LearnedPolicy.load(run)
    assert policy.config.q_head == 'joint'
    assert evaluate(policy, TEST, policy.env_config, episodes=30, seed=3).episodes == 30
    with pytest.raises(ValueError, match='q_head'):
        smoke('mtl', q_head='joint')


def test_scene_hold_out_keeps_every_target_of_a_trial_on_one_side():
    from ludo_policy.learners.loop import scene_of, validation_split

    names = [f'{r}-1-{t}/{k}' for r in range(1, 7) for t in range(1, 4) for k in range(4)]
    groups = [scene_of(n) for n in names]
    fit, val = validation_split(len(names), 0.2, seed=3, groups=groups)
    assert len(val) >= round(0.2 * len(names)) and len(fit) > 0
    assert not {groups[i] for i in fit} & {groups[i] for i in val}  # no scene on both sides
    assert np.array_equal(val, validation_split(len(names), 0.2, 3, groups=groups)[1])
    assert not np.array_equal(val, validation_split(len(names), 0.2, 4, groups=groups)[1])
    fit2, val2 = validation_split(2, 0.9, 0, groups=['a', 'b'])
    assert len(fit2) == 1 and len(val2) == 1  # never every group
    one = validation_split(5, 0.4, 0, groups=['a'] * 5)  # one scene: environments one by one
    assert len(one[1]) == 2 and np.array_equal(one[1], validation_split(5, 0.4, 0)[1])
    with pytest.raises(ValueError, match='val_by'):
        smoke('map', val_by='region')


def test_weight_average_acts_with_the_mean_of_the_last_epochs_weights():
    cfg = smoke('wmpl', epochs=4, weight_average=3)
    learner = Learner(cfg, 16)
    seen = []
    for epoch in range(1, 5):
        with torch.no_grad():  # stand-in for an epoch of updates: new online weights
            for p in learner.online.parameters():
                p.normal_()
        seen.append({k: v.clone() for k, v in learner.online.state_dict().items()})
        acting = learner.acting_network(epoch)
        assert (acting is learner.online) == (epoch == 1)  # epochs 2..4 are averaged
    for name, tensor in learner.average.state_dict().items():
        if tensor.dtype.is_floating_point:
            mean = torch.stack([s[name] for s in seen[1:]]).mean(0)
            torch.testing.assert_close(tensor, mean, msg=name)
    with pytest.raises(ValueError, match='weight_average'):
        smoke('wmpl', epochs=4, weight_average=-1)
    every = Learner(smoke('wmpl', epochs=2, weight_average=4), 16)  # a run shorter than N
    assert every.acting_network(1) is every.average  # averages from its first epoch


def test_table_histories_are_legal_walks_from_every_start_at_every_step():
    """table_histories: uniform starts, then t random in-region moves; every start view of
    every environment and every step 0..T_max-1 is drawn, each move is the table's move."""
    from ludo_policy.learners.replay import concat_batches, table_histories

    dyn = Dynamics(TRAIN, EnvConfig())
    rng = np.random.default_rng(0)
    b = table_histories(dyn, 20_000, 4, rng)
    starts_mask = np.asarray(TRAIN.valid, bool) & np.asarray(TRAIN.localisable, bool)
    starts = {(int(e), int(v)) for e, v in zip(*np.nonzero(starts_mask))}
    assert {(int(e), int(v)) for e, v in zip(b.env, b.views[:, 0])} == starts
    assert set(np.unique(b.t).tolist()) == {0, 1, 2, 3}
    for i in range(500):
        t = int(b.t[i])
        for s in range(t):
            assert not dyn.action_is_stop[b.actions[i, s]]
            assert dyn.next_view[b.views[i, s], b.actions[i, s]] == b.views[i, s + 1]
            assert dyn.can_view[b.env[i], b.views[i, s + 1]]
        assert (b.actions[i, t:] == -1).all() and (b.views[i, t:] == b.views[i, t]).all()
    assert (b.index == -1).all() and (b.weight == 1).all()
    both = concat_batches(b, b)
    assert both.env.shape == (40_000,) and both.views.shape == (40_000, 5)


def test_table_ratio_needs_the_full_backup_and_is_the_default_learners():
    assert make_config(DEFAULT_METHOD, 'quick').table_ratio == 1.0
    with pytest.raises(ValueError, match="'table_ratio' needs full_backup"):
        smoke('wmpl', table_ratio=0.5)
    with pytest.raises(ValueError, match="'table_ratio' must be in"):
        smoke('wmpl+fb', table_ratio=-1)
