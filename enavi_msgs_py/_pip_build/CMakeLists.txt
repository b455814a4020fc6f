# Builds eNavi's ROS interface packages (../event_camera_msgs, ../enavi_msgs) for a Python
# environment that has ROS 2 Jazzy from pip, and registers eNavi's node packages in the
# environment's ament index, as part of `pip install` of the eNavi project (scikit-build-core runs
# this file; see pyproject.toml). colcon ignores this folder (COLCON_IGNORE) and builds the two
# interface packages directly.
#
# Each package is configured, built and installed as its own CMake project, exactly as colcon
# would, into a staging prefix; the staged files then go into the wheel: Python modules into
# site-packages, libraries, headers and the ament index into the environment's prefix, where the
# ROS wheels keep theirs (their bootstrap puts <prefix>/lib on LD_LIBRARY_PATH).
cmake_minimum_required(VERSION 3.20)
project(enavi_ros_interfaces NONE)

option(ENAVI_BUILD_INTERFACES "Build event_camera_msgs and enavi_msgs into this Python environment" ON)
option(ENAVI_BUILD_EVENT_CAMERA_MSGS "Build event_camera_msgs too (OFF where it is installed already)" ON)

find_package(Python3 REQUIRED COMPONENTS Interpreter)

# eNavi's node packages, registered as ROS expects to find any package (always, also where colcon
# built the interfaces): a marker in the ament index, the package.xml in share/<package>/, and one
# executable per console script in lib/<package>/, where `ros2 run` and `ros2 pkg executables` look;
# each runs <prefix>/bin/<script>. The packages and their scripts come from the package.xml files and
# pyproject.toml's [project.scripts] (ros_packages.py). docs/robot-packaging.md has the details.
set(ENAVI_REPOSITORY "${CMAKE_CURRENT_SOURCE_DIR}/../..")
execute_process(
  COMMAND "${Python3_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/ros_packages.py" "${ENAVI_REPOSITORY}"
  OUTPUT_VARIABLE _node_packages
  RESULT_VARIABLE _node_packages_result
  ERROR_VARIABLE _node_packages_error
)
if(NOT _node_packages_result EQUAL 0)
  message(FATAL_ERROR "eNavi: ${_node_packages_error}")
endif()
foreach(_entry IN LISTS _node_packages)
  string(REPLACE "|" ";" _parts "${_entry}")
  list(GET _parts 0 ENAVI_PACKAGE)
  list(GET _parts 1 _executables)
  string(REPLACE "," ";" _executables "${_executables}")
  install(FILES "${ENAVI_REPOSITORY}/${ENAVI_PACKAGE}/package.xml"
    DESTINATION "${SKBUILD_DATA_DIR}/share/${ENAVI_PACKAGE}")
  file(WRITE "${CMAKE_CURRENT_BINARY_DIR}/ament_index/${ENAVI_PACKAGE}" "")
  install(FILES "${CMAKE_CURRENT_BINARY_DIR}/ament_index/${ENAVI_PACKAGE}"
    DESTINATION "${SKBUILD_DATA_DIR}/share/ament_index/resource_index/packages")
  foreach(ENAVI_EXECUTABLE IN LISTS _executables)
    configure_file(ros_run_wrapper.sh.in "${CMAKE_CURRENT_BINARY_DIR}/lib/${ENAVI_PACKAGE}/${ENAVI_EXECUTABLE}" @ONLY)
    install(PROGRAMS "${CMAKE_CURRENT_BINARY_DIR}/lib/${ENAVI_PACKAGE}/${ENAVI_EXECUTABLE}"
      DESTINATION "${SKBUILD_DATA_DIR}/lib/${ENAVI_PACKAGE}")
  endforeach()
  message(STATUS "eNavi: ROS package ${ENAVI_PACKAGE}: ${_executables}")
endforeach()

if(NOT ENAVI_BUILD_INTERFACES)
  message(STATUS "ENAVI_BUILD_INTERFACES=OFF: not building the ROS interface packages")
  return()
endif()

# The prefixes that hold the ROS wheels at build time. Under pip's isolated build these are
# temporary folders that are on sys.path but not on AMENT_PREFIX_PATH.
execute_process(
  COMMAND "${Python3_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/ros_build_env.py"
  OUTPUT_VARIABLE _ros_env
  RESULT_VARIABLE _ros_env_result
  ERROR_VARIABLE _ros_env_error
  OUTPUT_STRIP_TRAILING_WHITESPACE
)
if(NOT _ros_env_result EQUAL 0)
  message(FATAL_ERROR "eNavi: ${_ros_env_error}")
endif()
list(GET _ros_env 0 ROS_PREFIX_PATH)         # ':'-separated, for AMENT_PREFIX_PATH
list(GET _ros_env 1 ROS_PREFIX_LIST)         # ','-separated, for CMAKE_PREFIX_PATH
list(GET _ros_env 2 PYTHON_INSTALL_DIR)      # site-packages relative to a prefix
string(REPLACE "," ";" ROS_PREFIX_LIST "${ROS_PREFIX_LIST}")
string(REPLACE ";" "|" _cmake_prefix_path "${ROS_PREFIX_LIST}")
message(STATUS "eNavi: ROS wheels at ${ROS_PREFIX_PATH}")

set(STAGE_PREFIX "${CMAKE_CURRENT_BINARY_DIR}/stage")
include(ExternalProject)

set(_packages enavi_msgs)
if(ENAVI_BUILD_EVENT_CAMERA_MSGS)
  list(APPEND _packages event_camera_msgs)
endif()
foreach(_package IN LISTS _packages)
  ExternalProject_Add(${_package}
    SOURCE_DIR "${CMAKE_CURRENT_SOURCE_DIR}/../${_package}"
    BINARY_DIR "${CMAKE_CURRENT_BINARY_DIR}/${_package}"
    LIST_SEPARATOR |
    CMAKE_COMMAND ${CMAKE_COMMAND} -E env
      "AMENT_PREFIX_PATH=${ROS_PREFIX_PATH}" ENAVI_PIP_BUILD=1
      ${CMAKE_COMMAND}
    CMAKE_ARGS
      "-DCMAKE_INSTALL_PREFIX=${STAGE_PREFIX}"
      "-DCMAKE_PREFIX_PATH=${_cmake_prefix_path}"
      "-DCMAKE_BUILD_TYPE=Release"
      "-DBUILD_TESTING=OFF"
      "-DPython3_EXECUTABLE=${Python3_EXECUTABLE}"
      "-DPYTHON_EXECUTABLE=${Python3_EXECUTABLE}"
      "-DPYTHON_INSTALL_DIR=${PYTHON_INSTALL_DIR}"
    BUILD_ALWAYS ON
  )
endforeach()

# Python modules -> site-packages; everything else -> the environment's prefix.
install(DIRECTORY "${STAGE_PREFIX}/${PYTHON_INSTALL_DIR}/" DESTINATION "${SKBUILD_PLATLIB_DIR}")
install(DIRECTORY "${STAGE_PREFIX}/" DESTINATION "${SKBUILD_DATA_DIR}"
  PATTERN "python3*" EXCLUDE)
