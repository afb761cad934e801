# Defaults of the policy node (ludo_policy.policy_node). The episode parameters must match the
# replay_sim's (`ludo run` sets both from the same flags).
policy:
  ros__parameters:
    method: passive               # passive | random | forward | oracle
    policy: ''                    # a learned policy run directory instead of a method
    classifier: ''                # checkpoint whose trunk computes a learned policy's features
    epsilon: 0.0
    threads: 1                    # torch threads (learned policies)
    artifacts: artifacts
    tables: ''
    split: 1
    part: test
    episodes: 20
    seed: 0
    env: ''
    start_view: -1
    t_max: 4
    max_range: 4
    oob: discard
    gamma: 0.9
