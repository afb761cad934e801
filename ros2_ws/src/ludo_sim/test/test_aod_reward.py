"""Paper eq. 3 / eq. 5 on hand-computed cases (D1=0.5, D2=0.01, C=0.01, gamma=0.9)."""

from __future__ import annotations

import numpy as np
import pytest

from ludo_sim.aod.reward import (
    PAPER_REWARD,
    RewardConfig,
    discounted,
    reward,
    sigma,
    step_reward,
    terminal_reward,
)


def test_paper_constants():
    assert (PAPER_REWARD.d1, PAPER_REWARD.d2, PAPER_REWARD.c, PAPER_REWARD.gamma) == (
        0.5,
        0.01,
        0.01,
        0.9,
    )


@pytest.mark.parametrize(
    'terminal, recognised, is_stop, rng, expected',
    [
        (True, True, True, 1, 0.5),  # stop, recognised: +D1, no movement cost
        (True, False, True, 4, -0.5),  # stop, not recognised: -D1 (a stop's range costs nothing)
        (True, True, False, 3, 0.47),  # T_max-th move of 3 units, recognised: 0.5 - 0.01 * 3
        (True, False, False, 2, -0.52),  # final move of 2 units, not recognised
        # ongoing move of 4: -D2 - C * 4 (recognition is irrelevant)
        (
            False,
            True,
            False,
            4,
            -0.05,
        ),
        (False, False, False, 1, -0.02),
    ],
)
def test_eq3_hand_cases(terminal, recognised, is_stop, rng, expected):
    assert reward(terminal, recognised, is_stop, rng) == pytest.approx(expected, abs=1e-12)
    if terminal:
        assert terminal_reward(recognised, is_stop, rng) == pytest.approx(expected, abs=1e-12)
    else:
        assert step_reward(is_stop, rng) == pytest.approx(expected, abs=1e-12)


def test_vectorised_equals_scalar():
    rng = np.random.default_rng(0)
    term, reco, stop = (rng.random(50) < 0.5 for _ in range(3))
    ranges = rng.integers(1, 5, size=50)
    batch = reward(term, reco, stop, ranges)
    for i in range(50):
        assert batch[i] == pytest.approx(
            reward(bool(term[i]), bool(reco[i]), bool(stop[i]), int(ranges[i]))
        )
    np.testing.assert_array_equal(sigma(stop), np.where(stop, 0.0, 0.01))


def test_custom_config_and_discounting():
    cfg = RewardConfig(d1=1.0, d2=0.1, c=0.2, gamma=0.5)
    assert reward(True, True, False, 2, cfg) == pytest.approx(0.6)
    assert reward(False, False, False, 1, cfg) == pytest.approx(-0.3)
    # two moves of 1 then a recognised stop: -0.02 + 0.9 * -0.02 + 0.81 * 0.5
    assert discounted([-0.02, -0.02, 0.5]) == pytest.approx(-0.02 - 0.018 + 0.405)


@pytest.mark.parametrize(
    'field, value', [('d1', -1.0), ('c', -0.1), ('gamma', 0.0), ('gamma', 1.5)]
)
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        RewardConfig(**{field: value})
