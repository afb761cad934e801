# policy node defaults, generated from ludo_policy.policy_core.POLICY_PARAMS
# (edit that, then run `python tests/test_node_params.py --write`). Override with
# --ros-args -p NAME:=VALUE or another --params-file; every node also takes `executor`
# (single | events).
# The episode parameters must match the replay_sim's (`ludo run` sets both from the same flags).
policy:
  ros__parameters:
    # heuristic or reference policy by name (passive, random, forward, oracle)
    method: 'passive'
    # a learned policy run directory instead of a method
    policy: ''
    # checkpoint whose trunk computes a learned policy's features
    classifier: ''
    # epsilon-greedy exploration (0: greedy) (in [0, 1])
    epsilon: 0.0
    # torch threads (learned policies)
    threads: 1
    # holds cache/split<k>/<part>; the replay's episodes: give both nodes the same values (`ludo
    #   run` does)
    artifacts: 'artifacts'
    # a ViewTables directory instead of the artifacts' cache
    tables: ''
    # 1 (by trial) or 2 (by region) (one of 1, 2)
    split: 1
    # the part of the split (one of train, test)
    part: 'test'
    # episodes to run (>= 1)
    episodes: 20
    # evaluation seed (same seed = the episodes of `ludo policy eval`)
    seed: 0
    # pin one environment, e.g. '3-1-4/2'
    env: ''
    # pin the start view (-1: drawn from the seed)
    start_view: -1
    # decisions per episode at most (T_max) (>= 1)
    t_max: 4
    # moves of 1..A cells (A) (>= 1)
    max_range: 4
    # out-of-bounds moves: end the episode or masked (one of discard, mask)
    oob: 'discard'
    # discount of the return (in [0, 1])
    gamma: 0.9
