<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tissue_record</name>
  <version>0.1.0</version>
  <description>A run's files without ROS: run-folder layout, metrics, params files, bags</description>
  <maintainer email="maintainers@tissue-retraction.invalid">tissue retraction maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>tissue_contract</exec_depend>
  <exec_depend>tissue_model</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
