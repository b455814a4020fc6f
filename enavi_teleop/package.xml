<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>enavi_teleop</name>
  <version>0.1.0</version>
  <description>
    eNavi teleop: enavi-teleop, the joystick node (sensor_msgs/Joy to velocity commands with a
    deadman, episode and policy buttons).
  </description>
  <maintainer email="maintainers@enavi.dev">eNavi maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages (apt on the robot; the [ros] extra elsewhere). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>

  <export>
    <!-- Built and installed by pip (pyproject.toml), not by colcon: see docs/robot-packaging.md. -->
    <build_type>ament_python</build_type>
  </export>
</package>
