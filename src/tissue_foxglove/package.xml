<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tissue_foxglove</name>
  <version>0.1.0</version>
  <description>Foxglove WebSocket bridge for the graph (Foxglove SDK), its node and a protocol client</description>
  <maintainer email="maintainers@tissue-retraction.invalid">tissue retraction maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>tissue_contract</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <!-- PyPI: foxglove-sdk (the WebSocket server), rosbags (message definitions), websockets
       (tissue_foxglove.wsclient only); pinned in the workspace's requirements.txt. -->
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
