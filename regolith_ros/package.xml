<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>regolith_ros</name>
  <version>0.1.0</version>
  <description>The project's one place for rclpy utilities: the QoS profiles of docs/interfaces.md, stamp conversions, parameter rules and declaration from typed configs, and run_node(), the main() of every node.</description>
  <maintainer email="maintainers@regolith-excavation.org">Regolith excavation maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
