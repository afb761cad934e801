<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ludo_bringup</name>
  <version>0.1.0</version>
  <description>How the LUDO stack is started: the ludo CLI, node orchestrator, default parameter YAMLs, end-to-end demo, ludo doctor.</description>
  <maintainer email="maintainers@ludo-robotics.org">LUDO maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ludo_msgs_py</exec_depend>
  <exec_depend>ludo_sim</exec_depend>
  <exec_depend>ludo_perception</exec_depend>
  <exec_depend>ludo_policy</exec_depend>
  <exec_depend>ludo_bridge</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
