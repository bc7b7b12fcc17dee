<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>regolith_sim</name>
  <version>0.1.0</version>
  <description>The particle-terrain simulator: a MuJoCo Franka Panda with procedural tools digging granular regolith simulated with NVIDIA Warp, its depth-camera renderer, and their ROS 2 nodes.</description>
  <maintainer email="maintainers@regolith-excavation.org">Regolith excavation maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>  <!-- the robot's status (nodes/simulator.py) -->
  <exec_depend>rcl_interfaces</exec_depend>  <!-- ParameterDescriptor (nodes/parameters.py) -->
  <exec_depend>shape_msgs</exec_depend>
  <exec_depend>regolith_contract</exec_depend>
  <exec_depend>regolith_ros</exec_depend>
  <exec_depend>regolith_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>      <!-- render preview -->
  <exec_depend>python3-matplotlib</exec_depend>  <!-- tool pictures (procedural/export.py) -->
  <exec_depend>python3-pil</exec_depend>         <!-- tool pictures (procedural/export.py) -->
  <!-- No rosdep key: pip-installed from requirements/python.txt (scripts/setup.sh, docker/Dockerfile):
       mujoco, warp-lang, pin (pinocchio), example-robot-data (the Panda URDF), trimesh, manifold3d.
       The ROS packages 'pinocchio' and 'example-robot-data' are not used: on PYTHONPATH they would
       shadow the pins. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
