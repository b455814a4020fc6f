"""The synthetic eNavi world: robot-identical bags and a closed loop, with no robot.

Modules, from the world's parts to its shells:

- :mod:`enavi_sim.maps`, :mod:`enavi_sim.textures`: three floor plans with textured walls and
  furniture, three person paths each;
- :mod:`enavi_sim.person`: two subjects (clothing, height, gait) and how they walk a path;
- :mod:`enavi_sim.robot`: the Kobuki base (unicycle, limits, collisions) and its wheel odometry;
- :mod:`enavi_sim.expert`: the human-like teleoperator (delay, dead zone, jitter; Joy + Twist);
- :mod:`enavi_sim.render`, :mod:`enavi_sim.rig`: the numba ray caster and the beam-splitter rig
  (RGB -> event homography);
- :mod:`enavi_sim.event_camera`, :mod:`enavi_sim.rgb_camera`: v2e-style event pixels and an
  EMVA-style RGB sensor;
- :mod:`enavi_sim.clocks`, :mod:`enavi_sim.stream`: sensor / host / trigger clocks, EVT 3.0 words
  (``enavi_sync.codec.evt3``) cut into driver-like EventPackets;
- :mod:`enavi_sim.world`: one episode stepped trigger period by trigger period (the pure core);
- :mod:`enavi_sim.config`: every knob, episode specs, presets;
- :mod:`enavi_sim.episode`, :mod:`enavi_sim.cli`: rosbag2 folders with sidecars, ``enavi-sim``;
- :mod:`enavi_sim.node`: ``enavi-sim-node``, the world live in closed loop (the only rclpy user);
- :mod:`enavi_sim.analysis`: ``enavi-sim-analysis``, the lesson measures (expert correlations, RGB
  detector recall, event localisation) on decoded episodes.

The world's speed is measured by ``enavi-bench sim`` (:mod:`benchmarks.sim`).
"""
