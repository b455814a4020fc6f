"""The synthetic eNavi world: robot-identical bags and a closed loop, with no robot.

Scenes, person motion, expert, RGB rendering, event simulation and odometry; writes bags and runs
as a closed-loop node. Only the node module imports rclpy.
"""
