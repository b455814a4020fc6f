"""eNavi teleop: the joystick node (sensor_msgs/Joy -> Twist with a deadman and episode buttons)."""
