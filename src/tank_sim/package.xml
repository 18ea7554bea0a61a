<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tank_sim</name>
  <version>0.1.0</version>
  <description>In-process closed loop, run records (CSV), metrics and report-style plots of tank-line runs (pure).</description>
  <maintainer email="tank-line@example.com">Tank line team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>tank_msgs_py</exec_depend>
  <exec_depend>tank_plant</exec_depend>
  <exec_depend>tank_src_controllers</exec_depend>
  <exec_depend>tank_mpc</exec_depend>
  <exec_depend>tank_supervisor</exec_depend>
  <exec_depend>tank_alarms</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
