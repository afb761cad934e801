# Defaults of the Foxglove live view node (ludo_bridge.live_view_node, executable foxglove_view).
# `ludo run --foxglove [HOST:]PORT` starts it with this file and -p host:=... -p port:=...
foxglove_view:
  ros__parameters:
    host: 127.0.0.1         # this machine only; 0.0.0.0 serves every interface (only if asked)
    port: 8765              # the Foxglove WebSocket port (0: any free port)
