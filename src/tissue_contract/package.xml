<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tissue_contract</name>
  <version>0.1.0</version>
  <description>The wire contract (grid, topic names, QoS, message codecs, target) and the runtime its nodes share (BLAS pinning, process lifetime, node runner, doctor)</description>
  <maintainer email="maintainers@tissue-retraction.invalid">tissue retraction maintainers</maintainer>
  <license>Apache-2.0</license>
  <!-- rclpy: only qos (on first use), runtime.ros_node (the node runner) and runtime.discovery. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
