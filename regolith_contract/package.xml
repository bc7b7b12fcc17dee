<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>regolith_contract</name>
  <version>0.1.0</version>
  <description>The numpy-only contract every package of the project shares: Franka Panda constants, the observation and action layouts, the action-to-gain mapping, reward term names, the depth encoding and rotations.</description>
  <maintainer email="maintainers@regolith-excavation.org">Regolith excavation maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
