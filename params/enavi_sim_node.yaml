# enavi-sim-node: the synthetic world in closed loop (see enavi_sim/node.py).
# Run: enavi-sim-node --ros-args --params-file params/enavi_sim_node.yaml  (enavi-sim-node --help lists all)
# Publishes /event_camera/events, /image_raw, /camera_info, /odom (the robot's types and QoS), /clock
# (sim time: run the nodes under test with use_sim_time:=true) and ~/metrics (/enavi_sim/metrics,
# enavi_msgs/FollowingMetrics, reliable + transient_local, every metrics_period_s and at the end) and
# ~/person_truth (/enavi_sim/person_truth, enavi_msgs/PersonTruth: each frame's person box, simulation only);
# drives the base with geometry_msgs/Twist on command_topic (silence: the base stops after 0.6 s).
# Exits 0 half a wall second after the final metrics; Ctrl-C/SIGTERM stop it early with the metrics so far.
/**:
  ros__parameters:
    map: office_a                     # office_a (training), lab_b, hallway_c (held out)
    path: P1                          # the person's route: P1 simple, P2/P3 more turns
    subject: S1                       # S1 (dark clothes, tall) or S2 (light striped shirt)
    lighting: normal                  # normal or low
    duration_s: 30.0                  # simulated seconds, then final metrics and exit
    start_fraction: 0.0               # where along the path it starts: 0 its start (a straight), up to 1
    seed: 0
    event_width: 640                  # event sensor (at most 1280x720)
    event_height: 360
    rgb_width: 400                    # RGB camera (at most 1280x1024)
    rgb_height: 320
    real_time_factor: 0.0             # 0: as fast as possible; 1.0: real time
    wait_for_command_s: 0.0           # > 0: lock-step with the driver, wait up to this long per frame
    command_topic: /commands/velocity
    metrics_period_s: 1.0             # simulated seconds between ~/metrics messages
    metrics_file: ""                  # final metrics as YAML at exit ("": none), e.g. /tmp/run/metrics.yaml
    threads: 1                        # compute threads; 1 is best on a shared machine
    expert_drives: false              # true: the simulated teleoperator drives (commands ignored)
