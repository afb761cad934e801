"""Every hyper-parameter of the learners in one dataclass, and the named variants and configs.

``LearnerConfig`` is the whole description of a run (dumped next to it as ``config.json``).
The paper's methods and the world-model family differ only in a few switches
(``VARIANTS``): the TD target (joint, eq. 8, or per branch, MTL), prioritised replay, the
encoder's input features (raw or scene-purified, "SP") and the auxiliary loss with its target.
``CONFIGS`` holds the budgets: ``paper`` (Sec. VI-B: 100 epochs x 3000 episodes, 3000 test
episodes after each) and ``quick`` (a few minutes on one CPU core).
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from ludo_sim.aod.core import EnvConfig
from ludo_sim.aod.reward import RewardConfig

AUX_LOSSES = ('none', 'contrastive', 'reward', 'inverse', 'forward', 'pixel', 'jepa')
TD_MODES = ('joint', 'branch')
FEATURE_SOURCES = ('raw', 'purified')
IMAGE_NORMS = ('layer', 'none')
Q_HEADS = ('dual-branch', 'joint')
VAL_BY = ('env', 'scene')


@dataclass(frozen=True)
class LearnerConfig:
    # --- method switches (the only places methods differ)
    method: str = 'wmpl'  # name of the variant this config was built from
    td: str = 'joint'  # 'joint': eq. 8 on q_type + q_range; 'branch': MTL per-branch TD targets
    prioritized: bool = True  # prioritised replay (MAP family); False = uniform
    double: bool = False  # Double DQN targets (online argmax, target value); not in the paper
    # encoder image features: 'raw' or scene-purified ('purified', SP)
    feature_source: str = 'purified'
    aux: str = 'jepa'  # auxiliary world-model loss, one of AUX_LOSSES
    # what 'jepa' regresses: next view's 'raw' or 'purified' frozen features
    aux_target: str = 'purified'
    zeta: float = 1.0  # weight of the auxiliary loss (eq. 10)
    aux_normalize: bool = True  # L2-normalise prediction and target before the MSE (SPR style)
    # also feed the classifier's confidence at each view; not in the paper
    confidence_input: bool = False
    # also feed the classifier's predicted class at each view (one-hot; the label the perception
    # node publishes) and how many earlier views of the episode gave the same one: views that
    # agree are right far more often than their confidence says (`ludo policy probe
    # --agreement`), which a memoryless policy (fitted-q) cannot use. Not in the paper
    label_input: bool = False
    # with label_input: also read the class itself (its one-hot), not only the agreement count
    label_onehot: bool = True
    # --- budget
    epochs: int = 100  # training epochs
    episodes_per_epoch: int = 3000  # training episodes per epoch
    eval_episodes: int = 3000  # episodes per part (train, test) evaluated after each epoch
    num_envs: int = 64  # episodes stepped in parallel while collecting
    # --- DQN (paper Sec. VI-B)
    gamma: float = 0.9  # discount (eq. 5)
    lr: float = 1e-4  # Adam learning rate
    batch_size: int = 512  # transitions per gradient step
    buffer_size: int = 20_000  # replay capacity, transitions
    learning_starts: int = 5_000  # transitions in the buffer before the first update (thre)
    updates_per_step: float = 0.25  # gradient steps per collected transition
    target_update_episodes: int = 100  # hard target update every N_u episodes
    eps_start: float = 1.0  # epsilon-greedy start
    eps_end: float = 0.01  # epsilon floor
    eps_decay_episodes: float = 30_000.0  # e-folding episodes of the exponential epsilon decay
    max_grad_norm: float = 10.0  # gradient clipping (stability; not in the paper)
    # regularisation against the few train environments (not in the paper; 0 = off): dropout
    # on the online network's image features in each gradient step, and decoupled weight decay
    feature_dropout: float = 0.0
    weight_decay: float = 0.0
    per_alpha: float = 0.6  # prioritisation exponent
    per_beta_start: float = 0.4  # importance-sampling exponent, annealed to 1 over the run
    per_eps: float = 1e-3  # added to |TD error| priorities
    # --- networks
    image_hidden: int = 256  # per-step MLP width for image features
    small_hidden: int = 32  # per-step MLP width for bbox, azimuth, previous action
    state_dim: int = 256  # GRU hidden size = state s_t
    head_hidden: int = 256  # dueling branch hidden width
    predictor_hidden: int = 512  # l_psi hidden width (3 layers)
    # normalisation of the image features before their MLP (the paper names none): 'layer'
    # (LayerNorm) or 'none' (as cached, norm kept)
    image_norm: str = 'layer'
    # 'dual-branch': the paper's Q_phi, q = q_type + q_range (additive); 'joint': one dueling
    # branch over the 7*A joint actions (a direction can be worth differently at each range)
    q_head: str = 'dual-branch'
    contrastive_temperature: float = 0.1  # InfoNCE temperature
    contrastive_drop: float = 0.3  # feature-masking probability of the contrastive augmentation
    thumbnail_size: int = 32  # pixel reconstruction target side (predictive coding)
    # --- environment (must match the evaluator's)
    t_max: int = 4  # decisions per episode at most
    max_range: int = 4  # A
    oob: str = 'discard'  # out-of-bounds handling during training and evaluation
    # --- misc
    seed: int = 0  # seeds torch, numpy, the environment and evaluation
    threads: int = 1  # torch threads
    eval_seed_offset: int = 10_000  # evaluation seed = seed + offset (never the training stream)
    # share of the train environments held out of policy training (a seeded choice) and used to
    # select policy.pt and to tune on; 0 = select on the fitted train environments (the paper)
    val_fraction: float = 0.0
    # what is held out: 'env' (environments drawn one by one: other targets of the same trial,
    # same scenery, may be fitted) or 'scene' (whole trials, every target of one: held-out
    # scenery, as the test environments are)
    val_by: str = 'env'
    # for every move taken, also store the stop at the view it left (terminal, rewarded by the
    # classifier's answer there, which the replay simulator knows without flying): the value of
    # stopping is then learned at every visited history, not only where the policy stopped.
    # Not in the paper (eq. 8 learns from the interaction data alone)
    stop_counterfactuals: bool = False
    # mixed Monte-Carlo target weight beta (Ostrovski et al. 2017): y = (1 - beta) y_TD +
    # beta G_t, G_t the discounted return the episode really earned from step t (rows of an
    # episode still running keep y_TD). AOD episodes last <= T_max steps, so G_t is known soon and
    # is not inflated by a max over noisy bootstrapped values. 0 = off (the paper: eq. 8)
    mc_mix: float = 0.0
    # weight of one more auxiliary loss: from (s_t, a_t), classify the next view's annotated
    # occlusion level (none/partial/full; cross-entropy, masked at terminal steps). The labels
    # are the train environments' annotations, read in training only: the policy never observes
    # them, so it acts on the same inputs. 0 = off (not in the paper)
    occlusion_aux: float = 0.0
    # fit on at most this many of the (non-held-out) train environments, a seeded choice nested
    # across sizes (the 30 are among the 60); 0 = all. For data-scaling studies, not in the paper
    fit_envs: int = 0
    # --- learning from the whole enumerable environment (not in the paper; off in its methods)
    # full backup: at every sampled history h_t, regress Q(h_t, a) for *every* action a, not only
    # the one taken: the cached tables say where each move leads and what it pays, so the target
    # of a is its terminal reward (stop, leaving the data region, last decision) or its step
    # reward + gamma * max_a' Q_target(h_t + (a, o'_a), a') with the target GRU stepped once on
    # the view a leads to (7*A targets per sample instead of 1; fitted-q's backup with memory)
    full_backup: bool = False
    # with full_backup and the jepa loss: l_psi regresses the next views of this many random
    # in-region moves per sampled history (the tables give every move's next view), not the
    # taken move only
    aux_moves: int = 4
    # act only among the moves that stay in the data region (stop always allowed), as fitted-q
    # and confident-stop do: the drone knows where the survey's data ends
    mask_moves: bool = False
    # pick a bias added to the stop actions' Q-values at each epoch on the held-out train
    # environments (the best strict return over STOP_BIAS_GRID; needs val_fraction > 0) and act
    # with it: the values learned on the fitted environments over-value flying on new ones
    calibrate_stop: bool = False
    # act with the running mean of the online network's weights over the last N epoch ends
    # (stochastic weight averaging; 0 = the weights of that epoch; N >= epochs = every epoch):
    # a policy's test return moves by several points from one epoch to the next, its mean less
    weight_average: int = 0
    # with full_backup: each gradient step also regresses table_ratio * batch_size histories
    # drawn from the tables themselves, beside the replay's batch: a uniform start view, then
    # t ~ U{0..T_max-1} random in-region moves. Sampled episodes revisit the same starts and
    # moves; fitted-q's edge is every view of every fitted environment weighted alike (0 = off)
    table_ratio: float = 0.0

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> None:
            raise ValueError(f'learner config field {name!r} {why}, got {getattr(self, name)!r}')

        if self.td not in TD_MODES:
            bad('td', f'must be one of {TD_MODES}')
        if self.aux not in AUX_LOSSES:
            bad('aux', f'must be one of {AUX_LOSSES}')
        if self.image_norm not in IMAGE_NORMS:
            bad('image_norm', f'must be one of {IMAGE_NORMS}')
        if self.val_by not in VAL_BY:
            bad('val_by', f'must be one of {VAL_BY}')
        if self.q_head not in Q_HEADS:
            bad('q_head', f'must be one of {Q_HEADS}')
        if self.q_head == 'joint' and self.td == 'branch':
            bad('q_head', "'joint' has no branches for td='branch' (MTL) to target")
        for name in ('feature_source', 'aux_target'):
            if getattr(self, name) not in FEATURE_SOURCES:
                bad(name, f'must be one of {FEATURE_SOURCES}')
        for name in (
            'epochs',
            'episodes_per_epoch',
            'eval_episodes',
            'num_envs',
            'batch_size',
            'buffer_size',
            'target_update_episodes',
            't_max',
            'max_range',
            'threads',
            'state_dim',
            'aux_moves',
        ):
            if int(getattr(self, name)) < 1:
                bad(name, 'must be >= 1')
        if not 0 < self.gamma <= 1:
            bad('gamma', 'must be in (0, 1]')
        if self.zeta < 0 or self.lr <= 0 or self.updates_per_step <= 0:
            bad(
                'zeta' if self.zeta < 0 else 'lr' if self.lr <= 0 else 'updates_per_step',
                'is out of range',
            )
        if not 0 <= self.feature_dropout < 1:
            bad('feature_dropout', 'must be in [0, 1)')
        if self.occlusion_aux < 0:
            bad('occlusion_aux', 'must be >= 0')
        if not 0 <= self.mc_mix <= 1:
            bad('mc_mix', 'must be in [0, 1]')
        if not 0 <= self.val_fraction < 1:
            bad('val_fraction', 'must be in [0, 1)')
        if self.weight_decay < 0:
            bad('weight_decay', 'must be >= 0')
        if self.weight_average < 0:
            bad('weight_average', 'must be >= 0')
        if not 0 <= self.table_ratio <= 16:
            bad('table_ratio', 'must be in [0, 16]')
        if self.table_ratio and not self.full_backup:
            bad('table_ratio', 'needs full_backup (its rows have no taken action to fit)')
        if self.fit_envs < 0:
            bad('fit_envs', 'must be >= 0 (0 = all train environments)')
        if self.calibrate_stop and self.val_fraction <= 0:
            bad('calibrate_stop', 'needs held-out environments (val_fraction > 0)')
        if self.learning_starts > self.buffer_size:
            bad('learning_starts', f'must be <= buffer_size ({self.buffer_size})')

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = 'config') -> LearnerConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f'{source}: unknown learner config field(s) {", ".join(unknown)}')
        return cls(**data)

    def with_overrides(self, overrides: dict[str, str]) -> LearnerConfig:
        """Apply ``name=value`` strings (CLI ``--set``), converting to each field's type."""
        types = {f.name: f.type for f in fields(self)}
        values: dict[str, Any] = {}
        for name, text in overrides.items():
            if name not in types:
                raise ValueError(
                    f'--set {name}={text}: unknown field; known: {", ".join(sorted(types))}'
                )
            current = getattr(self, name)
            try:
                if isinstance(current, bool):
                    if text.lower() not in ('1', '0', 'true', 'false', 'yes', 'no'):
                        raise ValueError(text)
                    values[name] = text.lower() in ('1', 'true', 'yes')
                else:
                    values[name] = type(current)(text)
            except ValueError:
                raise ValueError(
                    f'--set {name}={text}: not a valid {type(current).__name__}'
                ) from None
        return replace(self, **values)


# Method switches. MAP is the "Vanilla" of the ablation; every other method is MAP plus the
# switches the paper names. '+sp' variants take scene-purified encoder inputs (Table IV/V).
_MAP = dict(td='joint', prioritized=True, feature_source='raw', aux='none', aux_target='raw')
VARIANTS: dict[str, dict[str, Any]] = {
    'map': dict(_MAP),
    'mtl': dict(_MAP, td='branch', prioritized=False),
    'ssl-map': dict(_MAP, aux='contrastive'),
    'ibe-map': dict(_MAP, feature_source='purified'),
    'wmpl': dict(_MAP, feature_source='purified', aux='jepa', aux_target='purified'),
    # Table V ablation: Vanilla (= map), JEPA, SP (= ibe-map), JEPA-IT, AOD-JEPA (= wmpl)
    'jepa': dict(_MAP, aux='jepa', aux_target='raw'),
    'jepa-it': dict(_MAP, aux='jepa', aux_target='purified'),
    'aod-jepa': dict(_MAP, feature_source='purified', aux='jepa', aux_target='purified'),
    # Table IV world-model family (without SP; '+sp' below adds it)
    'contrastive': dict(_MAP, aux='contrastive'),
    'reward-model': dict(_MAP, aux='reward'),
    'inverse-model': dict(_MAP, aux='inverse'),
    'forward-model': dict(_MAP, aux='forward'),
    'predictive-coding': dict(_MAP, aux='pixel'),
}
for _name in (
    'contrastive',
    'reward-model',
    'inverse-model',
    'forward-model',
    'predictive-coding',
    'jepa',
    'jepa-it',
):
    VARIANTS[f'{_name}+sp'] = dict(VARIANTS[_name], feature_source='purified')
# Not in the paper: WMPL that also sees the classifier's confidence at each view (what the
# perception node publishes with its label); the input the confident-stop reference lives on.
VARIANTS['wmpl+conf'] = dict(VARIANTS['wmpl'], confidence_input=True)
PAPER_METHODS = ('map', 'mtl', 'ssl-map', 'ibe-map', 'wmpl')
# Not in the paper: each paper method with two fixes of its value estimates, common to all so
# the methods still differ only where the paper says. Measured on the train environments (`ludo
# policy probe --policy RUN`), eq. 8's learners under-value stopping where they seldom stop and
# over-value moving (the max over noisy bootstrapped values); Double DQN targets and the stop
# counterfactuals address one each.
VALUE_FIXES: dict[str, Any] = dict(double=True, stop_counterfactuals=True)
for _name in PAPER_METHODS:
    VARIANTS[f'{_name}+value-fixes'] = dict(VARIANTS[_name], **VALUE_FIXES)
# ... and with the classifier's confidence as one more input at each view: what the image
# features say about the classifier's errors is specific to each environment (a probe fitted on
# some test environments predicts them on the others with AUC 0.60), its confidence carries over
for _name in PAPER_METHODS:
    VARIANTS[f'{_name}+value-fixes+conf'] = dict(
        VARIANTS[_name], **VALUE_FIXES, confidence_input=True
    )

# Not in the paper: WMPL (memory encoder, dueling dual-branch Q, l_psi world model) that learns
# from the whole enumerable train environment: full backups over every action at each sampled
# history, Double DQN targets, the classifier's confidence as an input, moves masked to the data
# region, 20 % of the train environments (whole trials) held out to pick the epoch and the stop
# bias. The
# default of `ludo policy train` (DEFAULT_METHOD).
VARIANTS['wmpl+fb'] = dict(
    VARIANTS['wmpl'],
    double=True,
    confidence_input=True,
    full_backup=True,
    mask_moves=True,
    calibrate_stop=True,
    val_fraction=0.2,
    val_by='scene',
    weight_average=4,
    table_ratio=1.0,
)
# ... that also observes the classifier's predicted class at each view (label_input): its memory
# can tell whether the views seen so far agree
VARIANTS['wmpl+fb+label'] = dict(VARIANTS['wmpl+fb'], label_input=True)
DEFAULT_METHOD = 'wmpl+fb'
# the stop biases calibrate_stop chooses from (Q units: D1 = 0.5 is a recognition's reward)
STOP_BIAS_GRID = (-0.05, 0.0, 0.025, 0.05, 0.075, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5)

# Budgets. 'quick' is sized for one CPU core in a few minutes (two seeds side by side on 2 cores).
_QUICK: dict[str, Any] = dict(
    epochs=8,
    episodes_per_epoch=1500,
    eval_episodes=1000,
    learning_starts=2000,
    buffer_size=20_000,
    batch_size=128,
    lr=5e-4,
    eps_decay_episodes=3000.0,
    target_update_episodes=100,
    updates_per_step=0.125,
    num_envs=32,
    image_hidden=128,
    state_dim=128,
    head_hidden=128,
    predictor_hidden=256,
)
CONFIGS: dict[str, dict[str, Any]] = {
    'paper': {},
    'quick': _QUICK,
    # the `ludo demo` budget: 'quick' with about a third of its episodes (fewer, shorter epochs,
    # smaller evaluations and replay)
    'demo': dict(
        _QUICK,
        epochs=5,
        episodes_per_epoch=800,
        eval_episodes=300,
        learning_starts=1000,
        buffer_size=10_000,
        eps_decay_episodes=1500.0,
    ),
    'smoke': dict(
        epochs=2,
        episodes_per_epoch=60,
        eval_episodes=40,
        learning_starts=64,
        buffer_size=2000,
        batch_size=32,
        eps_decay_episodes=50.0,
        target_update_episodes=20,
        num_envs=8,
        image_hidden=32,
        state_dim=32,
        head_hidden=32,
        predictor_hidden=32,
        small_hidden=8,
    ),
}


def make_config(
    method: str, config: str = 'quick', seed: int = 0, **overrides: Any
) -> LearnerConfig:
    """The LearnerConfig of a method under a named budget, with field overrides."""
    if method not in VARIANTS:
        raise ValueError(f'unknown learned method {method!r}; known: {", ".join(VARIANTS)}')
    if config not in CONFIGS:
        raise ValueError(f'unknown config {config!r}; known: {", ".join(CONFIGS)}')
    return LearnerConfig(
        method=method, seed=seed, **{**VARIANTS[method], **CONFIGS[config], **overrides}
    )


def describe(cfg: LearnerConfig) -> str:
    """The config as a two-column table (printed at start, CleanRL style)."""
    rows = [f'{f.name:<24} {getattr(cfg, f.name)!r}' for f in dataclasses.fields(cfg)]
    return '\n'.join(rows)


def env_config_of(cfg: LearnerConfig) -> EnvConfig:
    """The environment a learner of ``cfg`` trains in, which is the one it is evaluated in."""
    return EnvConfig(
        t_max=cfg.t_max, max_range=cfg.max_range, oob=cfg.oob, reward=RewardConfig(gamma=cfg.gamma)
    )
