<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tank_alarms</name>
  <version>0.1.0</version>
  <description>The line's alarm system (ISA-18.2): the alarm table, the alarm state machine, alarm KPIs and the alarm node.</description>
  <maintainer email="tank-line@example.com">Tank line team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tank_msgs_py</exec_depend>
  <exec_depend>tank_plant</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
