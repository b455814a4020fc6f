# event_camera_msgs: the upstream EventPacket interface, unchanged.
# Builds with colcon on an apt ROS 2 install and with scikit-build-core against the pip wheels
# (see ../_pip_build/CMakeLists.txt).
cmake_minimum_required(VERSION 3.16)
project(event_camera_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/EventPacket.msg"
  DEPENDENCIES std_msgs
)

include(${CMAKE_CURRENT_SOURCE_DIR}/../cmake/ros_wheels_fixups.cmake)
enavi_fix_ros_wheel_include_dirs()

ament_export_dependencies(rosidl_default_runtime)
enavi_forget_build_prefix()
ament_package()
