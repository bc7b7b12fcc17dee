<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>regolith_policy</name>
  <version>0.1.0</version>
  <description>DreamerV3 in PyTorch, the excavation environment API, the scripted scooping baseline and the policy/trainer ROS 2 node.</description>
  <maintainer email="maintainers@regolith-excavation.org">Regolith excavation maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>regolith_contract</exec_depend>
  <exec_depend>regolith_ros</exec_depend>
  <exec_depend>regolith_msgs</exec_depend>
  <exec_depend>regolith_sim</exec_depend>
  <exec_depend>regolith_osc_controller</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>  <!-- training plots -->
  <exec_depend>python3-tqdm</exec_depend>        <!-- training progress -->
  <!-- No rosdep key: pip-installed from requirements/python.txt (scripts/setup.sh, docker/Dockerfile):
       torch (CPU by default; docker/Dockerfile's TORCH_INDEX_URL for CUDA), safetensors. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
