<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>regolith_bringup</name>
  <version>0.1.0</version>
  <description>Brings the regolith excavation graph up from one YAML configuration on pip or native ROS 2 installs, and records every run to MCAP.</description>
  <maintainer email="maintainers@regolith-excavation.org">Regolith excavation maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>regolith_msgs</exec_depend>
  <exec_depend>regolith_contract</exec_depend>
  <exec_depend>regolith_ros</exec_depend>
  <exec_depend>regolith_sim</exec_depend>
  <exec_depend>regolith_osc_controller</exec_depend>
  <exec_depend>regolith_policy</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- No rosdep key: pip-installed from requirements/python.txt (scripts/setup.sh, docker/Dockerfile):
       mcap (bag writer); optional chunk codecs: backports.zstd or zstandard, lz4; foxglove-sdk
       (the Foxglove bridge's WebSocket server) and pin (its arm frames). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
