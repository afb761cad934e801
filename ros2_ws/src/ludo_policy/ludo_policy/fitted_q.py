"""fitted-q: finite-horizon fitted Q iteration on the *train* tables, a memoryless reference row.

The cached tables are the whole environment: for every train view and move they say where the
move leads and whether the classifier is right there. A learner that samples episodes (DQN,
WMPL) sees a few tens of thousands of those transitions; this row regresses all of them. One
network per number of decisions left (r = 1 .. T_max) maps the current view's observation
(image features, target box, classifier confidence, camera azimuth) to the value of each of the
7*A actions, by backward induction as the oracle's DP (``oracle.solve``), except that the value
of what follows a move is the *network's* estimate at the next view's observation, not the
true value there:

    Q_1(o, a)  = terminal reward of a (eq. 3: +-D1 at the view a ends at, minus its range cost)
    Q_r(o, a)  = terminal reward of a              if a stops or leaves the data region
               = step reward of a + gamma * max_a' Q_{r-1}(o', a')   otherwise (o': a's view)

Only the train environments' labels are used (a held-out share of them picks each stage's
epoch); at test time the policy sees only its current view's observation and the data-region
mask, like confident-stop. It has no memory: what it can do is what one view tells about where
the classifier will be right, which makes it the measure of how far the sampled-experience
learners are from what their inputs allow.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

from ludo_policy.evaluate import StepContext
from ludo_policy.oracle import Backup
from ludo_sim.aod.core import Dynamics, EnvConfig
from ludo_sim.aod.tables import ViewTables


@dataclass(frozen=True)
class FittedQConfig:
    hidden: int = 256  # width of the two hidden layers of each stage's MLP
    epochs: int = 6  # passes over the train transitions per stage (best held-out epoch kept)
    lr: float = 1e-3  # Adam learning rate
    weight_decay: float = 1e-4  # Adam L2, against the few train environments
    batch_size: int = 512  # views per gradient step (each with all its 7*A actions)
    val_fraction: float = 0.2  # share of train environments held out to pick each epoch
    seed: int = 0  # network initialisation, held-out draw and batch order
    threads: int = 1  # torch threads while fitting
    # share of the fitted environments' (view, action) pairs the fit may use, drawn once: < 1
    # asks how much of fitted-q's edge is coverage (a learner sees a few tens of thousands)
    coverage: float = 1.0


def observation_matrix(tables: ViewTables) -> np.ndarray:
    """float32 [N, V, D + 7]: what the drone has at each view: the scene-purified image features
    (raw ones where the cache has no purified), the target box, the classifier's confidence and
    the camera azimuth (sin, cos)."""
    feats = tables.features_purified if tables.features_purified is not None else tables.features
    if feats is None:
        raise ValueError('fitted-q needs cached image features (ludo cache build)')
    azimuth = np.deg2rad(np.asarray(tables.azimuth, np.float32))[..., None]
    return np.concatenate(
        [
            np.asarray(feats, np.float32),
            np.asarray(tables.bbox, np.float32),
            np.asarray(tables.confidence, np.float32)[..., None],
            np.sin(azimuth),
            np.cos(azimuth),
        ],
        axis=-1,
    )


@dataclass
class FittedQ:
    """The fitted stages (``stages[r - 1]``: r decisions left) and the input standardisation."""

    stages: list[Any]
    mean: np.ndarray
    std: np.ndarray
    config: FittedQConfig
    report: dict[str, Any] = field(default_factory=dict)
    loaded_from: Any = None  # the cache file it was read from (``cached_fit``), None if fitted

    def inputs(self, tables: ViewTables) -> Any:
        import torch

        x = observation_matrix(tables)
        if x.shape[-1] != self.mean.size:
            raise ValueError(
                f'fitted-q was fitted on {self.mean.size} observation inputs, these tables give '
                f'{x.shape[-1]} (another cache?)'
            )
        return torch.from_numpy(((x - self.mean) / self.std).astype(np.float32))


def _mlp(inputs: int, hidden: int, outputs: int) -> Any:
    import torch

    return torch.nn.Sequential(
        torch.nn.Linear(inputs, hidden),
        torch.nn.ReLU(),
        torch.nn.Linear(hidden, hidden),
        torch.nn.ReLU(),
        torch.nn.Linear(hidden, outputs),
    )


def fit_fitted_q(
    train: ViewTables,
    env_config: EnvConfig,
    config: FittedQConfig = FittedQConfig(),
    log: Callable[[str], None] | None = None,
) -> FittedQ:
    """Backward induction over the train tables, one stage per number of decisions left.

    Over 80 lines: one readable fitting loop, top to bottom.
    """
    import torch

    dynamics = Dynamics(train, env_config)
    n, v, k = dynamics.num_envs, dynamics.num_views, dynamics.num_actions
    valid = np.asarray(train.valid, bool)
    x = observation_matrix(train)
    mean = x[valid].mean(0)
    std = x[valid].std(0) + 1e-6
    inputs = torch.from_numpy(((x - mean) / std).reshape(n * v, -1).astype(np.float32))

    rng = np.random.default_rng(config.seed)
    held = np.zeros(n, bool)
    n_held = int(round(config.val_fraction * n)) if n > 1 else 0
    held[rng.choice(n, size=min(n_held, n - 1), replace=False)] = True
    env_of_row = np.repeat(np.arange(n), v)
    rows_ok = valid.reshape(-1)
    fit_rows = np.flatnonzero(rows_ok & ~held[env_of_row])
    val_rows = np.flatnonzero(rows_ok & held[env_of_row])

    backup = Backup.of(dynamics)  # the oracle's recursion, backed up through the networks
    can = backup.can  # [N, V, K] the action stays in the data region
    mask = torch.from_numpy(can.reshape(n * v, k).astype(np.float32))
    if not 0.0 < config.coverage <= 1.0:
        raise ValueError(f'FittedQConfig.coverage: {config.coverage} is not in (0, 1]')
    if config.coverage < 1.0:  # the transitions the fit regresses; held-out ones stay whole
        keep = np.random.default_rng(config.seed + 1).random((n * v, k)) < config.coverage
        keep |= held[env_of_row][:, None]
        mask = mask * torch.from_numpy(keep.astype(np.float32))

    def masked_mse(net: Any, rows: np.ndarray, target: Any) -> Any:
        err = (net(inputs[rows]) - target[rows]) ** 2 * mask[rows]
        return err.sum() / mask[rows].sum().clamp(min=1.0)

    fitted_entries = float(mask[torch.from_numpy(fit_rows)].sum())
    report: dict[str, Any] = {
        'held_out_envs': int(held.sum()),
        'transitions': int(fitted_entries),  # (view, action) pairs regressed per stage
        'stages': [],
    }
    stages = []
    value_next: np.ndarray | None = None  # [N, V] the fitted value with r - 1 decisions left
    with _torch_state(config.seed, config.threads):
        for r in range(1, env_config.t_max + 1):
            target = backup.q(value_next)
            y = torch.from_numpy(target.reshape(n * v, k).astype(np.float32))
            net = _mlp(inputs.shape[1], config.hidden, k)
            opt = torch.optim.Adam(net.parameters(), config.lr, weight_decay=config.weight_decay)
            best, best_epoch, best_state = np.inf, -1, None
            for epoch in range(config.epochs):
                net.train()
                order = rng.permutation(fit_rows)
                for lo in range(0, order.size, config.batch_size):
                    loss = masked_mse(net, order[lo : lo + config.batch_size], y)
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                net.eval()
                with torch.no_grad():
                    score = float(masked_mse(net, val_rows if val_rows.size else fit_rows, y))
                if score < best:
                    best, best_epoch = score, epoch
                    best_state = {name: t.clone() for name, t in net.state_dict().items()}
            net.load_state_dict(best_state)
            net.eval()
            with torch.no_grad():
                q = net(inputs).numpy().reshape(n, v, k)
            value_next = np.where(valid, np.where(can, q, -np.inf).max(2), 0.0)
            stages.append(net)
            report['stages'].append({'decisions_left': r, 'epoch': best_epoch, 'val_mse': best})
            if log is not None:
                log(
                    f'fitted-q: stage {r}/{env_config.t_max}: epoch {best_epoch}, held-out MSE '
                    f'{best:.4f}'
                )
    report['config'] = asdict(config)
    return FittedQ(stages, mean, std, config, report)


@contextlib.contextmanager
def _torch_state(seed: int, threads: int):
    """Seed torch and set its threads for the fit, then give the caller its state back."""
    import torch

    with torch.random.fork_rng(devices=[]), _torch_threads(threads):
        torch.manual_seed(seed)
        yield


@contextlib.contextmanager
def _torch_threads(threads: int):
    """torch's intra-op threads set to ``threads`` for the block, the caller's given back."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class FittedQPolicy:
    """Greedy on the fitted stage for the decisions left, over the moves that stay in the data
    region (stop always allowed); reads only the current view's observation."""

    name = 'fitted-q'

    def __init__(self, model: FittedQ, tables: ViewTables, t_max: int):
        if len(model.stages) != t_max:
            raise ValueError(f'fitted-q has {len(model.stages)} stages, the env has T_max {t_max}')
        self.model = model
        self.inputs = model.inputs(tables)  # [N, V, D] standardised observations
        self.t_max = t_max

    def reset(self, num_envs: int, seed: int) -> None:
        pass  # deterministic and memoryless

    def act(self, obs: dict[str, np.ndarray], ctx: StepContext) -> np.ndarray:
        import torch

        left = self.t_max - np.asarray(ctx.t)
        actions = np.empty(left.size, np.int64)
        # one thread: a few rows through a small MLP gain nothing from more, and after each
        # decision the other workers spin (2 cores: 58 decisions cost 0.64 s of CPU, 0.07 s on
        # one thread); the values are the same bits (a test compares them)
        with torch.no_grad(), _torch_threads(1):
            for r in np.unique(left):
                rows = left == r
                q = self.model.stages[r - 1](
                    self.inputs[ctx.env_index[rows], ctx.view[rows]]
                ).numpy()
                actions[rows] = np.where(ctx.action_mask[rows], q, -np.inf).argmax(1)
        return actions


def fitted_q_policy(
    tables: ViewTables,
    env_config: EnvConfig,
    train: ViewTables,
    config: FittedQConfig = FittedQConfig(),
) -> tuple[FittedQPolicy, dict[str, Any]]:
    """The fitted-q policy on ``tables``, fitted on ``train`` (once per train tables and
    settings: the evaluator asks for the train and the test part in turn)."""
    key = (env_config, config)
    if _LAST_FIT.get('train') is not train or _LAST_FIT.get('key') != key:
        _LAST_FIT.update(key=key, train=train, model=cached_fit(train, env_config, config))
    model = _LAST_FIT['model']
    return FittedQPolicy(model, tables, env_config.t_max), {'fitted_q': model.report}


_LAST_FIT: dict[str, Any] = {}
CACHE_FORMAT = 1  # of the fitted-network files: a file of another format is refitted
CACHE_FOLDER = 'fitted-q'  # beside the cached parts of a split (ARTIFACTS/cache/splitS/)
_KEY_LENGTH = 24  # hex chars of the key in a fit's file name, PART-KEY.pt
_TABLE_ARRAYS = tuple(
    f.name for f in fields(ViewTables) if f.name not in ('grid', 'env_names', 'meta')
)


def cached_fit(train: ViewTables, env_config: EnvConfig, config: FittedQConfig) -> FittedQ:
    """``fit_fitted_q``, kept on disk beside the cached train tables it was fitted on.

    Every process that evaluates or serves fitted-q (``ludo policy eval``, the policy node,
    ``ludo run``'s summary, the benchmark's cells) fitted it again; the fit itself is short but
    its optimiser imports torch's compiler stack (~1.2 s of CPU). The file is named by a hash of
    the tables' manifest and array files (size, mtime), the settings, the environment
    configuration and the torch version: other tables or settings are another file. A file
    that does not load, or whose key or shapes do not match, is refitted and replaced
    (written atomically); one that cannot be written is only not kept. A new file replaces
    the part's oldest ones (other settings or tables): the newest KEEP_FITS per part are
    kept. Tables not read from a cache folder (built in memory) are fitted every time, as
    before.
    """
    path = _cache_path(train, env_config, config)
    if path is not None:
        model = _load_fit(path, env_config, config)
        if model is not None:
            return model
    model = fit_fitted_q(train, env_config, config)
    if path is not None:
        with contextlib.suppress(OSError):
            _save_fit(path, model)
            _drop_older_fits(path)
    return model


# fits kept per part: the newest few, so cells of a benchmark's seeds (one setting each) that
# alternate on one part each find theirs; older ones (~3 MB each) are deleted
KEEP_FITS = 5


def _drop_older_fits(path: Any) -> None:
    """Delete all but the newest KEEP_FITS fits of ``path``'s part in its folder (``PART-KEY.pt``,
    ``path`` itself kept); nothing else is touched, and a file that cannot be deleted is left
    where it is."""
    import re

    part = path.name.rsplit('-', 1)[0]
    pattern = re.compile(rf'{re.escape(part)}-[0-9a-f]{{{_KEY_LENGTH}}}\.pt')
    others = []
    for other in path.parent.iterdir():
        if other.name != path.name and pattern.fullmatch(other.name):
            with contextlib.suppress(OSError):
                others.append((other.stat().st_mtime_ns, other.name, other))
    for _, _, other in sorted(others, reverse=True)[KEEP_FITS - 1 :]:
        with contextlib.suppress(OSError):
            other.unlink()


def _cache_path(train: ViewTables, env_config: EnvConfig, config: FittedQConfig) -> Any:
    """ARTIFACTS/cache/splitS/fitted-q/PART-HASH.pt when ``train`` is a cached part exactly as
    loaded (each array the whole memory map of its file, as the manifest lists it), else None
    (built in memory, a subset, an array replaced: fitted every time)."""
    import json
    from pathlib import Path

    import torch

    from ludo_sim.files import json_digest

    source = getattr(train.valid, 'filename', None)
    if not source:
        return None
    directory = Path(source).parent
    try:
        manifest_bytes = (directory / 'tables.json').read_bytes()
        listed = json.loads(manifest_bytes)['arrays']
        files = {name: (directory / f'{name}.npy').stat() for name in listed}
    except (OSError, ValueError, KeyError, TypeError):
        return None
    for name in _TABLE_ARRAYS:
        arr = getattr(train, name)
        if arr is None and name not in listed:
            continue
        if not (
            isinstance(arr, np.memmap)
            and name in listed
            and Path(arr.filename or '') == directory / f'{name}.npy'
            and list(arr.shape) == listed[name].get('shape')
            and arr.flags.c_contiguous
        ):
            return None
    key = [
        CACHE_FORMAT,
        manifest_bytes.decode('utf-8', 'replace'),
        sorted((name, st.st_size, st.st_mtime_ns) for name, st in files.items()),
        [repr(train.grid), list(train.env_names), repr(sorted(train.meta.items()))],
        asdict(config),
        repr(env_config),
        torch.__version__,
    ]
    digest = json_digest(key, _KEY_LENGTH, default=None)  # strict JSON, as the files were named
    return directory.parent / CACHE_FOLDER / f'{directory.name}-{digest}.pt'


def _save_fit(path: Any, model: FittedQ) -> None:
    import json

    import torch

    from ludo_sim.files import atomic_write

    payload = {
        'format': CACHE_FORMAT,
        'name': path.name,
        'stages': [net.state_dict() for net in model.stages],
        'mean': torch.from_numpy(np.array(model.mean)),
        'std': torch.from_numpy(np.array(model.std)),
        'report': json.dumps(model.report),
    }
    atomic_write(path, lambda fh: torch.save(payload, fh))


def _load_fit(path: Any, env_config: EnvConfig, config: FittedQConfig) -> FittedQ | None:
    """The fit kept at ``path``, or None (no file, or one not to trust: it is refitted)."""
    import json

    import torch

    if not path.is_file():
        return None
    try:
        payload = torch.load(path, map_location='cpu', weights_only=True)
        if payload['format'] != CACHE_FORMAT or payload['name'] != path.name:
            return None
        mean, std = payload['mean'].numpy(), payload['std'].numpy()
        stages = []
        for state in payload['stages']:
            net = _mlp(mean.size, config.hidden, state['4.weight'].shape[0])
            net.load_state_dict(state)  # strict: a missing or misshapen tensor raises
            stages.append(net.eval())
        report = json.loads(payload['report'])
    except Exception:  # a damaged file, whatever the damage, is refitted, never trusted
        return None
    if len(stages) != env_config.t_max or report.get('config') != asdict(config):
        return None
    return FittedQ(stages, mean, std, config, report, loaded_from=path)
