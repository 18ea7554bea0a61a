<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tank_foxglove</name>
  <version>0.1.0</version>
  <description>Live view of the tank line in Foxglove: a bridge node serving the system topics over the Foxglove WebSocket protocol (ros2msg schemas, raw CDR), with operator commands from the client.</description>
  <maintainer email="tank-line@example.com">Tank line team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tank_msgs_py</exec_depend>
  <exec_depend>tank_plant</exec_depend>
  <exec_depend>tank_alarms</exec_depend>
  <!-- From PyPI (requirements.txt), no rosdep keys: foxglove-sdk; and ros2_lite's api
       (message definitions, fields from JSON), which colcon skips. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
