# Defaults of the replay_sim node (ludo_sim.replay_node). `ludo run` passes this file with
# --params-file and overrides what its flags set; `-p replay_sim.NAME=VALUE` overrides any entry.
replay_sim:
  ros__parameters:
    artifacts: artifacts          # holds cache/split<k>/<part> (the per-view tables)
    tables: ''                    # a ViewTables directory instead of the artifacts' cache
    data: ''                      # dataset root; '' = stand-in frames drawn from the tables
    split: 1
    part: test
    episodes: 20
    seed: 0
    env: ''                       # pin one environment, e.g. '3-1-4/2'
    start_view: -1                # pin the start view (-1: drawn from the seed)
    rate_hz: 0.0                  # most observations per second (0: as fast as the graph answers)
    motion: teleport              # teleport | vehicle
    t_max: 4
    max_range: 4
    oob: discard
    gamma: 0.9
    min_observation_subscribers: 2   # perception + policy
    min_result_subscribers: 0
    result_timeout_s: 10.0
    vehicle_timeout_s: 60.0
    arrive_tolerance_m: 2.0
    exit_when_done: false
    policy_name: ''
    slice_size: 0                 # resize published slices to N x N px (0: as stored)
    resend_after_s: 2.0           # publish an unanswered observation again (same stamp; 0: never)
