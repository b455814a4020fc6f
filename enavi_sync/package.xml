<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>enavi_sync</name>
  <version>0.1.0</version>
  <description>
    eNavi synchronization: the EVT 3.0 codec, trigger/frame/odometry alignment into synchronized
    (RGB, event histogram, action) frames, the HDF5 episode files and dataset, and enavi-sync-node,
    the same synchronization online.
  </description>
  <maintainer email="maintainers@enavi.dev">eNavi maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages (apt on the robot; the [ros] extra elsewhere). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>event_camera_msgs</exec_depend>
  <exec_depend>enavi_msgs</exec_depend>

  <!-- Python packages that have a rosdep key; the others come from pip with eNavi itself
       (pyproject.toml's dependencies). -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-h5py</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <export>
    <!-- Built and installed by pip (pyproject.toml), not by colcon: see docs/robot-packaging.md. -->
    <build_type>ament_python</build_type>
  </export>
</package>
