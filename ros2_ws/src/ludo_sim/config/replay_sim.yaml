# replay_sim node defaults, generated from ludo_sim.replay.REPLAY_PARAMS
# (edit that, then run `python tests/test_node_params.py --write`). Override with
# --ros-args -p NAME:=VALUE or another --params-file; every node also takes `executor`
# (single | events).
# `-p replay_sim.NAME=VALUE` (ludo run) overrides any entry.
replay_sim:
  ros__parameters:
    # holds cache/split<k>/<part> (the per-view tables)
    artifacts: 'artifacts'
    # a ViewTables directory instead of the artifacts' cache
    tables: ''
    # dataset root; '' = stand-in frames drawn from the tables
    data: ''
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
    # most observations per second (0: as fast as the graph answers) (>= 0)
    rate_hz: 0.0
    # teleport (decisions move the UAV at once) or vehicle (follow /ludo/vehicle/state) (one of
    #   teleport, vehicle)
    motion: 'teleport'
    # decisions per episode at most (T_max) (>= 1)
    t_max: 4
    # moves of 1..A cells (A) (>= 1)
    max_range: 4
    # out-of-bounds moves: end the episode or masked (one of discard, mask)
    oob: 'discard'
    # discount of the return (in [0, 1])
    gamma: 0.9
    # wait for this many subscribers of the image (perception + policy) (>= 0)
    min_observation_subscribers: 2
    # wait for this many subscribers of the results (>= 0)
    min_result_subscribers: 0
    # seconds for the final view's perception result (> 0)
    result_timeout_s: 10.0
    # seconds for the vehicle to reach the decided cell (> 0)
    vehicle_timeout_s: 60.0
    # the vehicle is at the cell within this (> 0)
    arrive_tolerance_m: 2.0
    # exit after the last episode
    exit_when_done: false
    # the policy's name in the results ('': from its decisions)
    policy_name: ''
    # publish slices resized to N x N px (0: as stored) (>= 0)
    slice_size: 0
    # annotations: publish the dataset's target box; detector: publish the full frame and the
    #   slice camera instead (the detection node finds the box) (one of annotations, detector)
    boxes: 'annotations'
    # publish an unanswered observation again after this long, same stamp (0: never) (>= 0)
    resend_after_s: 2.0
