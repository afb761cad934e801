<?xml version="1.0" encoding="UTF-8"?>
<!--
  LUDO's Fast DDS defaults (ludo_msgs_py.rosenv sets FASTRTPS_DEFAULT_PROFILES_FILE to this file
  for LUDO's processes unless the user names a file of their own).

  A reliable writer learns that a reader has a sample only from the reader's ACKNACK, which the
  reader sends when the writer's heartbeat asks for it. Fast DDS's default heartbeat period is
  3 s, so a node stopping right after its last message (the replay after its last episode
  result) waited up to its 2 s limit (node_main.wait_for_acks) for acknowledgements of samples
  its readers already had, and `ludo run` took ~2 s longer to stop. 100 ms asks sooner; a writer
  with nothing unacknowledged sends no periodic heartbeat, so an idle graph costs nothing.
  Every other setting is Fast DDS's default; the ROS QoS of each topic still comes from the
  topic table (ludo_msgs_py.topics).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="ludo_default_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
