# foxglove_view node defaults, generated from ludo_bridge.live_view.VIEW_PARAMS
# (edit that, then run `python tests/test_node_params.py --write`). Override with
# --ros-args -p NAME:=VALUE or another --params-file; every node also takes `executor`
# (single | events).
# `ludo run --foxglove [HOST:]PORT` starts it with this file and host, port.
foxglove_view:
  ros__parameters:
    # interface to listen on (127.0.0.1: this machine only; 0.0.0.0 serves every interface, only
    #   if asked)
    host: '127.0.0.1'
    # the Foxglove WebSocket port (0: any free port) (in [0, 65535])
    port: 8765
