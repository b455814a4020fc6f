# enavi-teleop behind joy's game_controller_node (ros2 run joy game_controller_node), which maps
# every pad SDL knows (Xbox, F710 in either mode, PlayStation, ...) onto SDL's game-controller
# layout, so one file fits them all:
#
#   axes:    0 left stick X (left +)    1 left stick Y (forward +)
#            2 right stick X (left +)   3 right stick Y (forward +)
#            4 left trigger (rest 0, pressed -1)   5 right trigger (rest 0, pressed -1)
#   buttons: 0 A/cross   1 B/circle   2 X/square   3 Y/triangle   4 Back/Select   5 Guide
#            6 Start   7 left stick press   8 right stick press   9 left shoulder (LB/L1)
#            10 right shoulder (RB/R1)   11-14 d-pad up, down, left, right
#
# Drive: hold the left shoulder (deadman), left stick for speed, right stick to turn, right
# shoulder for turbo; A / B start and stop an episode; Start (with the deadman held) enables the
# policy, Back disables it.
# Run: enavi-teleop --ros-args --params-file params/teleop_game_controller.yaml
/**:
  ros__parameters:
    publish_rate_hz: 30.0
    joy_timeout_s: 0.5
    enable_button: 9              # left shoulder: deadman
    turbo_button: 10              # right shoulder
    axis_linear: 1                # left stick, forward positive
    axis_angular: 2               # right stick, left positive
    scale_linear_mps: 0.3
    scale_angular_rps: 1.0
    turbo_scale_linear_mps: 0.6
    turbo_scale_angular_rps: 1.8
    dead_zone: 0.1
    expo: 0.3
    max_linear_accel_mps2: 0.6
    max_linear_decel_mps2: 1.2
    max_angular_accel_rps2: 4.0
    max_angular_decel_rps2: 6.0
    start_episode_button: 0       # A / cross
    stop_episode_button: 1        # B / circle
    enable_policy_button: 6       # Start
    disable_policy_button: 4      # Back / Select
    enable_policy_needs_deadman: true
    joy_topic: joy
    velocity_topic: commands/velocity
    stamped: false
    frame_id: base_link
    joystick_device: ""           # this layout is SDL's; the built-in reader gives the Linux one
    start_episode_service: /enavi_recorder/start_episode
    stop_episode_service: /enavi_recorder/stop_episode
    policy_enable_service: /enavi_policy_node/enable
    diagnostics_period_s: 1.0
