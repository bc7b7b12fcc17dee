cmake_minimum_required(VERSION 3.16)
project(regolith_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(shape_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/OscCommand.msg"
  "msg/JointEffortCommand.msg"
  "msg/ExcavationMetrics.msg"
  "msg/RewardTerms.msg"
  "msg/Heightfield.msg"
  "msg/ToolGeometry.msg"
  "msg/Episode.msg"
  "srv/ResetEpisode.srv"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs shape_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
