<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ros2_lite</name>
  <version>0.1.0</version>
  <description>
    The `ros2` verbs the project needs (run, topic, node, bag) with ros2cli's syntax, on top of
    rclpy and rosbags, for venvs built from PyPI wheels where ros2cli and rosbag2 are missing.
    COLCON_IGNORE keeps colcon from building it on a full ROS 2 install, where the real ros2cli
    and rosbag2 are used instead.
  </description>
  <maintainer email="tank-line@example.com">Tank line team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rosidl_parser</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosidl_adapter</exec_depend>
  <!-- and rosbags (PyPI only, no rosdep key): pip installs it from requirements.txt -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>std_msgs</test_depend>
  <test_depend>geometry_msgs</test_depend>
  <test_depend>sensor_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
