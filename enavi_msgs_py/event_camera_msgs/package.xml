<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>event_camera_msgs</name>
  <version>2.0.0</version>
  <description>
    The EventPacket message of metavision_driver and event_camera_codecs, byte-identical to the
    upstream event_camera_msgs package, built here for Python environments that install ROS 2
    from pip. On a robot where ros-jazzy-event-camera-msgs is installed from apt, skip this
    package (colcon build --packages-skip event_camera_msgs).
  </description>
  <maintainer email="maintainers@enavi.dev">eNavi maintainers</maintainer>
  <license>Apache-2.0</license>
  <author email="bernd.pfrommer@gmail.com">Bernd Pfrommer</author>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>std_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
