# enavi_msgs: eNavi's own interfaces. The .msg files are the single source of truth: this build
# generates the rclpy/C/C++ typesupport from them, and enavi_msgs_py.typestore() reads the same
# files for rosbags.
cmake_minimum_required(VERSION 3.16)
project(enavi_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TriggerEvent.msg"
  "msg/TopicStatus.msg"
  "msg/RecorderStatus.msg"
  "msg/SyncedObservation.msg"
  "msg/FollowingMetrics.msg"
  "msg/PersonTruth.msg"
  DEPENDENCIES std_msgs sensor_msgs geometry_msgs
)

include(${CMAKE_CURRENT_SOURCE_DIR}/../cmake/ros_wheels_fixups.cmake)
enavi_fix_ros_wheel_include_dirs()

ament_export_dependencies(rosidl_default_runtime)
enavi_forget_build_prefix()
ament_package()
