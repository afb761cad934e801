# mavlink_bridge node defaults, generated from ludo_bridge.bridge.BRIDGE_PARAMS
# (edit that, then run `python tests/test_node_params.py --write`). Override with
# --ros-args -p NAME:=VALUE or another --params-file; every node also takes `executor`
# (single | events).
# `ludo run --vehicle` sets connection_url and data_root; see ludo_bridge/README.md.
mavlink_bridge:
  ros__parameters:
    # udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT
    connection_url: 'udpout:127.0.0.1:14560'
    # mission (upload + AUTO) or guided (ArduPilot GUIDED targets; PX4 OFFBOARD setpoints) (one
    #   of mission, guided)
    fly_mode: 'mission'
    # home = environment origin [lat, lon, alt AMSL]
    origin: [28.22, 112.99, 45.0]
    # dataset root: the geofence uses its grid; with env, its origin.json overrides origin
    data_root: ''
    # environment id (e.g. 3-1-4) whose origin is read from data_root
    env: ''
    # cruise speed of each waypoint
    speed_m_s: 8.0
    # hover time at each waypoint
    hover_s: 2.0
    # take a photo at each waypoint
    take_photo: true
    # gimbal command: pitchyaw (DO_GIMBAL_MANAGER_PITCHYAW) or mount (DO_MOUNT_CONTROL) (one of
    #   pitchyaw, mount)
    gimbal: 'pitchyaw'
    # margin around the grid volume that is still allowed
    geofence_margin_m: 5.0
    # no waypoint above this relative altitude
    max_altitude_m: 260.0
    # no waypoint faster than this
    max_speed_m_s: 15.0
    # a goal is reached within this distance
    reach_tolerance_m: 1.0
    # give a goal up after this long
    reach_timeout_s: 120.0
    # GLOBAL_POSITION_INT rate asked with SET_MESSAGE_INTERVAL
    telemetry_hz: 10.0
    # rate of /ludo/vehicle/state, /ludo/uav/pose, /ludo/uav/fix (> 0)
    state_rate_hz: 5.0
    # wait this long for the first heartbeat
    connect_timeout_s: 30.0
    # a heartbeat older than this is a lost link (hold)
    heartbeat_timeout_s: 3.0
    # COMMAND_ACK timeout per attempt
    command_timeout_s: 1.0
    # retries of a command without ACK
    command_retries: 3
    # mission protocol timeout per step
    mission_item_timeout_s: 1.0
    # re-sends per mission step
    mission_retries: 5
    # arming attempts (back-off between them)
    arm_attempts: 8
    # take-off/hold mode name; empty: the autopilot's (ArduPilot GUIDED, PX4 LOITER)
    mode_guided: ''
    # mission mode name; empty: the autopilot's (ArduPilot AUTO, PX4 MISSION)
    mode_auto: ''
    # hold mode name; empty: the autopilot's (ArduPilot LOITER, PX4 LOITER)
    mode_hold: ''
    # PX4 OFFBOARD position setpoint stream rate (10..50 Hz)
    setpoint_hz: 20.0
    # MAVLink 2 signing key file (32 bytes, 64 hex digits or a passphrase)
    signing_key_file: ''
