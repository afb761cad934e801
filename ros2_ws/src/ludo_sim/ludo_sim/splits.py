"""Train/test splits of the AOD environments (paper Sec. III-D) and the refined subset.

* ``trial``  (split 1): the first three trials of every subregion train, trials 4-5 test.
* ``region`` (split 2): regions 1-6 train, regions 7-10 test.
  Worlds with other counts keep the paper's proportion: the first ``ceil(0.6 * N)`` of the
  N sorted trial numbers (resp. region numbers) train and the rest test, but at least one value
  is held out when N >= 2 (N = 5 trials -> 3/2, N = 10 regions -> 6/4, N = 2 -> 1/1, N = 1 -> 1/0).
* ``refined``: the paper keeps 50 of the 200 multi-target environments "while maintaining scene
  diversity" without publishing the list. Rule used here (deterministic, no randomness): for every
  region and every trial number take ONE subregion, cycling through the region's subregions
  (subregion index = (region position + trial position) mod number of subregions, moving on to
  the next subregion having that trial if it is absent). Every region, every trial and every
  subregion stay represented; with 10 regions x 4 subregions x 5 trials this gives exactly
  10 x 5 = 50 environments (500 single-target envs), 30/20 under both splits.
  Both splits are then applied to the subset.

Open-area environments (region ``k``) are never in an AOD train or test list: they are extra
classifier-training data (``Split.classifier_train``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from ludo_sim.layout import EnvId

SCHEMES = ('trial', 'region')
TRAIN_SHARE = 0.6
# ``--split k`` of every ``ludo`` command -> scheme (the one table; split 1 = trial, 2 = region)
SPLIT_IDS: dict[int, str] = {1: 'trial', 2: 'region'}
SPLIT_HELP = (
    '1: by trial, 2: by region. The first 60%% of the sorted trial (region) numbers train, '
    'the rest test, at least one held out: 5 trials -> 1-3 / 4-5, 10 regions -> 1-6 / 7-10, '
    '2 trials (tiny) -> 1 / 2; a world with one region has no split-2 test part'
)


@dataclass(frozen=True)
class Split:
    scheme: str  # 'trial' | 'region'
    refined: bool
    train: tuple[EnvId, ...]  # AOD training environments (multi-target)
    test: tuple[EnvId, ...]
    open_area: tuple[EnvId, ...]  # classifier-only environments
    train_values: tuple[str, ...]  # the trial numbers / region names that train

    @property
    def name(self) -> str:
        return f'{self.scheme}{"-refined" if self.refined else ""}'

    @property
    def classifier_train(self) -> tuple[EnvId, ...]:
        """Environments whose unoccluded slices may train the classifier: AOD train + open area."""
        return self.train + self.open_area

    def to_dict(self) -> dict:
        return {
            'name': self.name,
            'scheme': self.scheme,
            'refined': self.refined,
            'train_values': list(self.train_values),
            'train': [str(e) for e in self.train],
            'test': [str(e) for e in self.test],
            'open_area': [str(e) for e in self.open_area],
        }


def train_count(n: int) -> int:
    """How many of n sorted trial/region values train (the paper's 3-of-5 and 6-of-10)."""
    if n <= 1:
        return n
    return min(n - 1, math.ceil(TRAIN_SHARE * n))


def _region_key(region: str) -> tuple[int, int | str]:
    return (0, int(region)) if region.isdigit() else (1, region)


def refined_subset(envs: Iterable[EnvId]) -> list[EnvId]:
    """One subregion per (region, trial), cycling through the subregions (see module doc)."""
    aod = sorted({e for e in envs if not e.is_open_area})
    regions = sorted({e.region for e in aod}, key=_region_key)
    trials = sorted({e.trial for e in aod})
    have = set(aod)
    chosen = []
    for r_pos, region in enumerate(regions):
        subs = sorted({e.subregion for e in aod if e.region == region})
        for t_pos, trial in enumerate(trials):
            start = (r_pos + t_pos) % len(subs)
            for k in range(len(subs)):
                env = EnvId(region, subs[(start + k) % len(subs)], trial)
                if env in have:
                    chosen.append(env)
                    break
    return sorted(chosen)


def make_split(envs: Iterable[EnvId], scheme: str = 'trial', refined: bool = False) -> Split:
    """Split environment ids by trial or region (optionally of the refined subset)."""
    if scheme not in SCHEMES:
        raise ValueError(f'split scheme {scheme!r} unknown; expected one of {", ".join(SCHEMES)}')
    envs = sorted(set(envs))
    open_area = tuple(e for e in envs if e.is_open_area)
    aod: Sequence[EnvId] = [e for e in envs if not e.is_open_area]
    if refined:
        aod = refined_subset(aod)
    if scheme == 'trial':
        values = sorted({e.trial for e in aod})
        train_values = set(values[: train_count(len(values))])
        train = tuple(e for e in aod if e.trial in train_values)
        shown = tuple(str(v) for v in sorted(train_values))
    else:
        values = sorted({e.region for e in aod}, key=_region_key)
        train_values = set(values[: train_count(len(values))])
        train = tuple(e for e in aod if e.region in train_values)
        shown = tuple(sorted(train_values, key=_region_key))
    test = tuple(e for e in aod if e not in set(train))
    return Split(scheme, refined, train, test, open_area, shown)
