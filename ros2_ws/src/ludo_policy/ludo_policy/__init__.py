"""Active observation policies: memory encoder, dual-branch dueling DQN, WMPL/AOD-JEPA and
baselines, trainer, benchmark, policy node."""
