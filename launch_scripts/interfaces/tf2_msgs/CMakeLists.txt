# Only tf2_msgs/TFMessage, from its public definition, for virtual environments without a system
# ROS: the identical message text gives the identical type hash as upstream tf2_msgs. Never built
# by colcon (see ../COLCON_IGNORE); setup.sh builds it only when tf2_msgs is not importable.
cmake_minimum_required(VERSION 3.8)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
