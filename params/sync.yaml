# enavi-sync-node and enavi-convert: how event packets, RGB frames, odometry and commands become
# synchronized observations. enavi-convert reads the same file (--params) and ignores the node's
# own keys (the last block). Every key is declared by enavi-sync-node (tests check it).
/**:
  ros__parameters:
    # output images (RGB and event histogram), pixels
    output_width: 320
    output_height: 180
    # enavi-calibrate's output; "" = uncalibrated: RGB scaled onto the event frame
    homography_file: ""
    # event windows: between_triggers = the paper's (t_{i-1}, t_i]; fixed_duration = (t_i - fixed_window_us, t_i]
    window_mode: between_triggers
    fixed_window_us: 33333
    max_window_us: 1000000
    # the trigger edge that marks an RGB exposure, and its EXT_TRIGGER channel
    trigger_edge: rising
    trigger_channel: 0
    min_trigger_interval_us: 5000
    # frame <-> trigger association (latencies: trigger edge -> RGB host stamp)
    frame_latency_min_us: 0
    frame_latency_us: 22300
    match_tolerance_us: 14000
    max_interpolated_periods: 3
    trigger_wait_s: 1.0
    # sensor -> host clock map
    clock_bucket_us: 100000
    clock_window_buckets: 600
    # labels: windows without samples
    odom_max_gap_s: 0.1
    command_hold_s: 0.6
    # bad input
    corrupt_packets: fail
    max_repaired_fraction: 0.5
    # episode files (enavi-convert only): deflate = any HDF5 reader; blosc-lz4 = faster, larger, needs the plugin
    compression: deflate
    # topics
    events_topic: /event_camera/events
    image_topic: /image_raw
    odom_topic: /odom
    commands_topic: /commands/velocity
    # enavi-sync-node only
    observation_topic: /enavi/observation
    odom_timeout_s: 0.1
    expire_period_s: 0.02
    diagnostics_period_s: 1.0
    events_qos_depth: 1000
    image_qos_depth: 10
    event_width: 0
    event_height: 0
