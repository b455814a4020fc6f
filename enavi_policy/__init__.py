"""eNavi policies: the ENP models and everything around them.

The ENP models (RGB, Event, Fusion), dataset, training, evaluation, export, the policy node and
the detector+PID baseline. Only the node modules import rclpy.
"""
