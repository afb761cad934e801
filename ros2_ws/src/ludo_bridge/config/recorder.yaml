# mcap_recorder node defaults, generated from ludo_bridge.recorder.RECORDER_PARAMS
# (edit that, then run `python tests/test_node_params.py --write`). Override with
# --ros-args -p NAME:=VALUE or another --params-file; every node also takes `executor`
# (single | events).
# `ludo run --record FILE` starts it with this file and output, metadata; see ../RECORDING.md.
mcap_recorder:
  ros__parameters:
    # the .mcap file to write, or a rosbag2 bag directory (any path not ending in .mcap:
    #   DIR/DIR_0.mcap + metadata.yaml); required, an existing one is refused
    output: ''
    # replace an existing output file
    overwrite: false
    # topics: not set here: topic-table topics to record (ludo_msgs_py.topics.TOPICS)
    # also record other /ludo/* topics seen in the graph
    discover: true
    # run metadata, a JSON object: config, checkpoints (role -> path), dataset_root,
    #   dataset_fingerprint, or other objects (one section each)
    metadata: ''
    # zstd | lz4 | none
    compression: 'zstd'
    # bytes per chunk before it is written (a SIGKILL loses at most one)
    chunk_size: 65536
    # seconds after which a non-full chunk is written anyway
    flush_period: 1.0
