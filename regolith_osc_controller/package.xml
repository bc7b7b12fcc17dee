<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>regolith_osc_controller</name>
  <version>0.1.0</version>
  <description>Pinocchio operational space controller with per-step stiffness and damping (and the differential-IK baseline) for the Franka Panda, and its ROS 2 node.</description>
  <maintainer email="maintainers@regolith-excavation.org">Regolith excavation maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>regolith_contract</exec_depend>
  <exec_depend>regolith_ros</exec_depend>
  <exec_depend>regolith_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- No rosdep key: pip-installed from requirements/python.txt (scripts/setup.sh, docker/Dockerfile):
       pin (pinocchio); the ROS package 'pinocchio' is not used: on PYTHONPATH it would shadow the pin. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
