"""eNavi synchronization: from raw sensor streams to synchronized training tuples.

The EVT 3.0 codec, trigger/frame/odometry alignment, event histograms, the RGB->event homography,
the HDF5 episode format, the offline converter, calibration and the online sync node. Only the
node module imports rclpy.
"""
