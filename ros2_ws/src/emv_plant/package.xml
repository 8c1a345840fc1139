<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>emv_plant</name>
  <version>0.1.0</version>
  <description>EMV actuator plant side: the four papers' actuator models, the simulator node, the hardware driver, its guard and fake device.</description>
  <maintainer email="dev@emv-bench.local">EMV testbench developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>emv_common</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
