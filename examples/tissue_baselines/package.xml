<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tissue_baselines</name>
  <version>0.1.0</version>
  <description>Example estimator plugin: inverse-distance weighting (idw) and thin-plate spline (tps) interpolation of the observed displacements</description>
  <maintainer email="maintainers@tissue-retraction.invalid">tissue retraction maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>tissue_contract</exec_depend>
  <exec_depend>tissue_estimator</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- calibrate.py and evaluate.py (not installed) also read tissue_model. -->
  <test_depend>tissue_model</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
