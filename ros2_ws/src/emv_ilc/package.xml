<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>emv_ilc</name>
  <version>0.1.0</version>
  <description>Cycle-to-cycle iterative learning (SVD ILC) and the supervisor node of the EMV testbench.</description>
  <maintainer email="dev@emv-bench.local">EMV testbench developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>emv_common</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>emv_plant</exec_depend>
  <exec_depend>emv_controller</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
