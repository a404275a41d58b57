<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tissue_gym</name>
  <version>0.1.0</version>
  <description>The sheet world as Gymnasium environments, the planners as policies, a learned policy and its planner node</description>
  <maintainer email="maintainers@tissue-retraction.invalid">tissue retraction maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>tissue_contract</exec_depend>
  <exec_depend>tissue_model</exec_depend>
  <exec_depend>tissue_sim</exec_depend>
  <exec_depend>tissue_estimator</exec_depend>
  <exec_depend>tissue_planner</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
