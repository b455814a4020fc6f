# enavi-teleop for a Logitech F710 wireless gamepad with its back switch at X (XInput mode). In
# that mode the receiver (USB 046d:c21f, "Logitech Gamepad F710") runs on the Linux xpad driver
# and numbers its controls exactly like an Xbox 360 pad, in the Linux joystick layout that
# joy_linux, joy's joy_node and enavi-teleop's /dev/input/js* reader publish. Keep the MODE light
# off: with it on, the left stick and the d-pad swap. In D mode (DirectInput) the pad numbers its
# right stick and its face, Back and Start buttons differently: keep the switch at X.
#
#   axes:    0 left stick X (left +)    1 left stick Y (forward +)   2 LT (rest +1, pressed -1)
#            3 right stick X (left +)   4 right stick Y (forward +)  5 RT (rest +1, pressed -1)
#            6 d-pad X (left +)         7 d-pad Y (up +)
#   buttons: 0 A   1 B   2 X   3 Y   4 LB   5 RB   6 Back   7 Start   8 Logitech (Guide)
#            9 left stick press   10 right stick press
#
# Drive: hold LB (deadman), left stick for speed, right stick to turn, RB for turbo; A / B start
# and stop an episode; Start (with LB held) enables the policy, Back disables it.
# Run: enavi-teleop --ros-args --params-file params/teleop_f710.yaml
/**:
  ros__parameters:
    publish_rate_hz: 30.0
    joy_timeout_s: 0.5            # the F710 radio drops out at range: half a second, then stop
    enable_button: 4              # LB: deadman
    turbo_button: 5               # RB
    axis_linear: 1                # left stick, forward positive
    axis_angular: 3               # right stick, left positive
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
    start_episode_button: 0       # A
    stop_episode_button: 1        # B
    enable_policy_button: 7       # Start
    disable_policy_button: 6      # Back
    enable_policy_needs_deadman: true
    joy_topic: joy
    velocity_topic: commands/velocity
    stamped: false
    frame_id: base_link
    joystick_device: ""
    start_episode_service: /enavi_recorder/start_episode
    stop_episode_service: /enavi_recorder/stop_episode
    policy_enable_service: /enavi_policy_node/enable
    diagnostics_period_s: 1.0
