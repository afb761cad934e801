# Defaults of the MCAP recorder node (ludo_bridge.recorder_node, executable mcap_recorder).
# `ludo run --record FILE` starts it with this file and `-p output:=FILE`; see ../RECORDING.md.
mcap_recorder:
  ros__parameters:
    output: ''              # the .mcap file to write (required); an existing file is refused
    overwrite: false        # replace an existing output file
    discover: true          # also record /ludo/* topics that are not in the topic table
    metadata: ''            # run metadata, a JSON object: config, checkpoints, dataset_root, ...
    compression: zstd       # zstd | lz4 | none
    chunk_size: 65536       # bytes per chunk before it is written (a SIGKILL loses at most one)
    flush_period: 1.0       # seconds after which a non-full chunk is written anyway
    # topics: every row of ludo_msgs_py.topics.TOPICS unless given here as a list
