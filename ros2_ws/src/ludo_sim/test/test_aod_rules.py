"""The paper's episode rules have one home (ludo_sim.aod.rules): the env config, the reward's
discount, the evaluating commands' options and the replay/policy node parameters agree with it."""

import argparse

from ludo_sim.aod import rules
from ludo_sim.aod.core import EnvConfig
from ludo_sim.aod.options import add_episode_options, env_config_from_args
from ludo_sim.replay import EPISODE_PARAMS


def test_env_config_defaults_are_the_rules():
    cfg = EnvConfig()
    assert (cfg.t_max, cfg.max_range, cfg.oob, cfg.reward.gamma) == (
        rules.T_MAX,
        rules.MAX_RANGE,
        rules.OOB,
        rules.GAMMA,
    )


def test_command_options_default_to_the_env_config():
    p = argparse.ArgumentParser()
    add_episode_options(p)
    assert env_config_from_args(p.parse_args([])) == EnvConfig()
    oob = next(a for a in p._actions if a.dest == 'oob')
    assert tuple(oob.choices) == rules.OOB_MODES


def test_node_parameters_default_to_the_env_config():
    params = {p.name: p for p in EPISODE_PARAMS}
    cfg = EnvConfig()
    assert params['t_max'].default == cfg.t_max
    assert params['max_range'].default == cfg.max_range
    assert params['oob'].default == cfg.oob
    assert tuple(params['oob'].choices) == rules.OOB_MODES
    assert params['gamma'].default == cfg.reward.gamma
