"""The synchronization core: trigger, frame and odometry alignment, event windows, the RGB warp.

Pure (arrays and dataclasses, no rclpy): :mod:`~enavi_sync.core.synchronizer` turns event packets,
images, odometry and commands into synchronized frames, for the converter and the node alike.
"""
