<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tank_plant</name>
  <version>0.1.0</version>
  <description>Tanks-in-series plant model (pure), the plant node, and the PLC simulator and OPC UA I/O.</description>
  <maintainer email="tank-line@example.com">Tank line team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>tank_msgs_py</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- The PLC certificates (tank_plant.plc_pki). OPC UA itself is asyncua, from PyPI only
       (requirements.txt): no rosdep key. -->
  <exec_depend>python3-cryptography</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
