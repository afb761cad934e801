"""The paper's published numbers (real ATRNet-LUDO data), transcribed from its LaTeX tables.

``PAPER[suite][method][(split, stage)] = (return, accuracy, movement distance)``; the paper's
"Accuracy" is our recognition rate. Rows are keyed by registry method names (the suite's rows
say which paper row each method is). A (split, stage) the paper does not report is absent and
shows as '-' in tables.md. The zeta sweep is a figure without numbers in the source: no entry.
"""

from __future__ import annotations

Numbers = tuple[float, float, float]  # return, accuracy (recognition rate), movement distance

# \label{tab2}: "Comparison of numerical results of different AOD policy learning methods under
# two dataset partition schemes" (Split 1 = by trial, Split 2 = by region; Train and Test stages).
_TABLE2: dict[str, dict[tuple[int, str], Numbers]] = {
    'map': {
        (1, 'train'): (0.146, 0.685, 2.708),
        (2, 'train'): (0.184, 0.733, 2.700),
        (1, 'test'): (0.071, 0.600, 2.660),
        (2, 'test'): (0.031, 0.557, 2.98),
    },
    'mtl': {
        (1, 'train'): (0.146, 0.681, 2.624),
        (2, 'train'): (0.186, 0.724, 2.588),
        (1, 'test'): (0.069, 0.594, 2.566),
        (2, 'test'): (0.038, 0.558, 2.598),
    },
    'ssl-map': {
        (1, 'train'): (0.155, 0.702, 2.954),
        (2, 'train'): (0.192, 0.747, 2.832),
        (1, 'test'): (0.071, 0.605, 2.888),
        (2, 'test'): (0.030, 0.554, 2.994),
    },
    'ibe-map': {
        (1, 'train'): (0.133, 0.667, 2.534),
        (2, 'train'): (0.151, 0.693, 2.636),
        (1, 'test'): (0.086, 0.615, 2.488),
        (2, 'test'): (0.044, 0.570, 3.068),
    },
    'wmpl': {
        (1, 'train'): (0.155, 0.703, 2.894),
        (2, 'train'): (0.185, 0.741, 2.854),
        (1, 'test'): (0.096, 0.634, 2.830),
        (2, 'test'): (0.057, 0.592, 3.342),
    },
    'random': {
        (1, 'train'): (-0.103, 0.445, 6.372),
        (2, 'train'): (-0.087, 0.467, 6.380),
        (1, 'test'): (-0.115, 0.429, 6.252),
        (2, 'test'): (-0.138, 0.400, 6.270),
    },
    'forward': {
        (1, 'train'): (-0.117, 0.419, 3.552),
        (2, 'train'): (-0.09, 0.460, 3.590),
        (1, 'test'): (-0.122, 0.413, 3.498),
        (2, 'test'): (-0.161, 0.355, 3.450),
    },
}

# \label{tab4}: "Gain comparison of world model training with different SSL architectures on the
# MAP baseline policy learning method" (test environments; the text and MAP's row, equal to
# Table II's split 1 test row, place it on split 1). Rows "w/o SP" then "w/ SP".
_TABLE4: dict[str, dict[tuple[int, str], Numbers]] = {
    'map': {(1, 'test'): (0.071, 0.600, 2.660)},
    'contrastive': {(1, 'test'): (0.065, 0.597, 2.832)},
    'reward-model': {(1, 'test'): (0.072, 0.603, 2.814)},
    'inverse-model': {(1, 'test'): (-0.037, 0.536, 5.726)},
    'forward-model': {(1, 'test'): (0.068, 0.600, 2.800)},
    'predictive-coding': {(1, 'test'): (0.075, 0.608, 2.808)},
    'jepa': {(1, 'test'): (0.083, 0.623, 3.070)},  # "AOD-JEPA" w/o SP
    'ibe-map': {(1, 'test'): (0.085, 0.613, 2.520)},  # "MAP" w/ SP
    'contrastive+sp': {(1, 'test'): (0.077, 0.608, 2.742)},
    'reward-model+sp': {(1, 'test'): (0.083, 0.613, 2.708)},
    'inverse-model+sp': {(1, 'test'): (-0.001, 0.576, 5.332)},
    'forward-model+sp': {(1, 'test'): (0.086, 0.617, 2.652)},
    'predictive-coding+sp': {(1, 'test'): (0.089, 0.620, 2.592)},
    'aod-jepa': {(1, 'test'): (0.096, 0.634, 2.830)},  # "AOD-JEPA" w/ SP
}

# \label{tab5}: "Numerical evaluation results of agent-learned policies under different WMPL
# configurations in training and test environments" (split 1: Vanilla's rows are Table II's MAP).
_TABLE5: dict[str, dict[tuple[int, str], Numbers]] = {
    'map': {(1, 'train'): (0.146, 0.685, 2.708), (1, 'test'): (0.071, 0.600, 2.660)},  # Vanilla
    'jepa': {(1, 'train'): (0.189, 0.750, 3.098), (1, 'test'): (0.083, 0.623, 3.070)},
    'ibe-map': {(1, 'train'): (0.132, 0.666, 2.558), (1, 'test'): (0.085, 0.613, 2.520)},  # SP
    'jepa-it': {(1, 'train'): (0.172, 0.727, 3.062), (1, 'test'): (0.082, 0.622, 3.070)},
    'aod-jepa': {(1, 'train'): (0.155, 0.703, 2.894), (1, 'test'): (0.096, 0.634, 2.830)},
}

PAPER: dict[str, dict[str, dict[tuple[int, str], Numbers]]] = {
    'table2': _TABLE2,
    'table4': _TABLE4,
    'table5': _TABLE5,
    'zeta': {},
}
PAPER_LABEL = 'its real ATRNet-LUDO data, Tables II, IV and V'
PAPER_COLUMN = 'paper real-data'  # the column group of tables.md


def paper_numbers(suite: str, method: str, split: int, stage: str) -> Numbers | None:
    """The paper's (return, accuracy, distance) of a row, or None where the paper has none."""
    return PAPER.get(suite, {}).get(method, {}).get((split, stage))
