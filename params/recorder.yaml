# enavi-recorder: --ros-args --params-file params/recorder.yaml
# Every key is a parameter the node declares (README.md, "Recording").
/**:
  ros__parameters:
    output_folder: "~/enavi_recordings"   # one subfolder per episode: rosbag2 bag + enavi_episode.yaml
    storage: "mcap"                       # or "sqlite3"
    flush_interval_s: 1.0                 # bag made durable + readable at least this often (a kill loses <= this)
    fsync: true                           # finished segments survive power loss, not only a killed process
    writer_queue_max_mb: 512.0            # messages waiting for the disk; beyond it they are dropped and counted
    max_episode_duration_s: 0.0           # automatic split (0: off)
    min_disk_free_mb: 2048.0              # refuse to start / end the episode below this
    auto_start: false
    tune_malloc: true                     # large buffers on glibc's heap: about half the writer's CPU
    subscription_depth: 100
    events_subscription_depth: 1000       # packets the executor may fall behind: 4 s of the EVK4's ~4 ms ones
    # /joy buttons that start/stop episodes (-1: none). enavi-teleop's own episode buttons call
    # ~/start_episode and ~/stop_episode; set these only when enavi-teleop does not.
    start_button: -1
    stop_button: -1
    expected_trigger_rate_hz: 30.0
    trigger_rate_tolerance: 0.1           # warn when the rising-edge rate is off by more than 10 %
    frame_latency_s: 0.025                # rising edge (packet stamp) -> RGB frame stamp, nominal; then measured
    quiet_timeout_s: 1.0
    status_rate_hz: 1.0
    discovery_period_s: 0.5
    warning_throttle_s: 5.0
    topics:
      events: "/event_camera/events"
      image: "/image_raw"
      camera_info: "/camera_info"
      odom: "/odom"
      commands: "/commands/velocity"
      joy: "/joy"
      tf: "/tf"
      tf_static: "/tf_static"
    types:
      events: "event_camera_msgs/msg/EventPacket"
      image: "sensor_msgs/msg/Image"
      camera_info: "sensor_msgs/msg/CameraInfo"
      odom: "nav_msgs/msg/Odometry"
      commands: "geometry_msgs/msg/Twist"   # geometry_msgs/msg/TwistStamped with a stamped teleop
      joy: "sensor_msgs/msg/Joy"
      tf: "tf2_msgs/msg/TFMessage"
      tf_static: "tf2_msgs/msg/TFMessage"
    # extra_topics: ["/battery_state:sensor_msgs/msg/BatteryState"]   # further topics (default none)
    # The next episode's description (may be changed between episodes: ros2 param set).
    episode:
      map: "lab"
      path: "P1"
      subject: "S1"
      lighting: "normal"
      operator: ""
      notes: ""
      calibration: false
