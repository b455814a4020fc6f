"""eNavi policies: the ENP models and everything around them.

- :mod:`enavi_policy.model`: the ENP models (RGB, Event, Fusion), their configuration,
  preprocessing, checkpoints and ONNX export, and the detector+PID baseline;
- :mod:`enavi_policy.training`: the episode dataset, training (one variant, DDP, the sweep) and
  evaluation;
- :mod:`enavi_policy.runtime`: the model runners, command shaping and ``enavi-policy-node`` (the
  only rclpy user).
"""
