<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tank_launch</name>
  <version>0.1.0</version>
  <description>The launch layer of the tank line: node specs, deployments, processes, respawn, the bag recorder and the run coordinator.</description>
  <maintainer email="tank-line@example.com">Tank line team</maintainer>
  <license>Apache-2.0</license>

  <!-- ros2_lite (this repository, pip only: ament index and graph helpers) is not a
       colcon package; on a full ROS install ros2cli takes its place. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>tank_msgs_py</exec_depend>
  <exec_depend>tank_plant</exec_depend>
  <exec_depend>tank_sim</exec_depend>
  <exec_depend>tank_supervisor</exec_depend>
  <exec_depend>tank_alarms</exec_depend>
  <!-- the parameter files: the nodes' parameter tables -->
  <exec_depend>tank_src_controllers</exec_depend>
  <exec_depend>tank_mpc</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
