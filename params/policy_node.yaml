# enavi-policy-node on the robot. Run:
#   enavi-policy-node --ros-args --params-file params/policy_node.yaml -p model_path:=/path/fusion.onnx
# It starts disabled; enable it from the joystick (deadman + Start) or with the ~/enable service.
/**:
  ros__parameters:
    model_path: ""                 # exported .onnx file (enavi-export --format onnx) or checkpoint folder
    backend: auto                  # auto: a folder -> torch, a file -> onnx; baseline: detector + PID
    baseline_detector: hog         # backend baseline: hog or yolo (model_path: an enavi-eval report); oracle: simulation only
    oracle_truth_topic: /enavi_sim/person_truth   # baseline_detector oracle: enavi-sim-node's ground truth
    yolo_weights: yolov8n.pt
    providers: [cpu]               # Jetson: [tensorrt, cuda, cpu] with onnxruntime-gpu installed
    onnx_threads: 2
    onnx_spin_wait: false          # true: a little faster on an idle CPU, but steals it from the drivers
    tensorrt_cache_dir: ""         # e.g. ~/.cache/enavi/tensorrt: the first TensorRT build takes minutes
    torch_device: cpu
    observation_topic: /enavi/observation
    observation_qos_depth: 2
    velocity_topic: commands/velocity
    stamped: false
    frame_id: base_link
    teleop_active_topic: /enavi_teleop/active
    diagnostics_period_s: 1.0
    statistics_window: 1000
    publish_rate_hz: 30.0
    observation_timeout_s: 0.2     # an action whose observation is older: zero instead
    max_linear_mps: 0.5            # the Kobuki's top speed is 0.7 m/s; the demonstrations stay near 0.35
    max_angular_rps: 1.5
    max_linear_accel_mps2: 0.8
    max_linear_decel_mps2: 1.5
    max_angular_accel_rps2: 4.0
    max_angular_decel_rps2: 6.0
    smoothing_time_constant_s: 0.0
    start_enabled: false
    require_teleop: true           # no enavi-teleop heartbeat: no driving (simulation: false)
    teleop_timeout_s: 0.5
    teleop_holdoff_s: 0.5
