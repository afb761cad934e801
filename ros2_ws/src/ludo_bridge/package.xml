<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ludo_bridge</name>
  <version>0.1.0</version>
  <description>Graph edge: MAVLink bridge node, SITL-style vehicle emulator, mission export, MCAP recorder node, bag replay evaluation.</description>
  <maintainer email="maintainers@ludo-robotics.org">LUDO maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ludo_msgs_py</exec_depend>
  <exec_depend>ludo_sim</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
