# enavi-teleop for an Xbox 360 / Xbox One / Xbox Series pad on the Linux xpad driver (USB cable
# or the Xbox wireless adapter), read through the Linux joystick layout: joy_linux, joy's joy_node
# and enavi-teleop's own /dev/input/js* reader all number it this way. (joy's
# game_controller_node renumbers every pad: use teleop_game_controller.yaml with it.)
#
#   axes:    0 left stick X (left +)    1 left stick Y (forward +)   2 LT (rest +1, pressed -1)
#            3 right stick X (left +)   4 right stick Y (forward +)  5 RT (rest +1, pressed -1)
#            6 d-pad X (left +)         7 d-pad Y (up +)
#   buttons: 0 A   1 B   2 X   3 Y   4 LB   5 RB   6 Back/View   7 Start/Menu   8 Guide
#            9 left stick press   10 right stick press
#
# Drive: hold LB (deadman), left stick forward/back for speed, right stick left/right to turn;
# hold RB too for turbo. A starts a recorder episode, B stops it. Start enables the policy (with
# LB held: release LB to hand over), Back disables it. Pressing LB at any time takes control back.
# Run: enavi-teleop --ros-args --params-file params/teleop_xbox.yaml
/**:
  ros__parameters:
    publish_rate_hz: 30.0
    joy_timeout_s: 0.5            # joy's autorepeat_rate (20 Hz by default) keeps Joy flowing
    enable_button: 4              # LB: deadman
    turbo_button: 5               # RB
    axis_linear: 1                # left stick, forward positive
    axis_angular: 3               # right stick, left positive (REP-103: positive yaw turns left)
    scale_linear_mps: 0.3
    scale_angular_rps: 1.0
    turbo_scale_linear_mps: 0.6   # the Kobuki's top speed is 0.7 m/s
    turbo_scale_angular_rps: 1.8
    dead_zone: 0.1
    expo: 0.3
    max_linear_accel_mps2: 0.6
    max_linear_decel_mps2: 1.2
    max_angular_accel_rps2: 4.0
    max_angular_decel_rps2: 6.0
    start_episode_button: 0       # A
    stop_episode_button: 1        # B
    enable_policy_button: 7       # Start / Menu
    disable_policy_button: 6      # Back / View
    enable_policy_needs_deadman: true
    joy_topic: joy
    velocity_topic: commands/velocity
    stamped: false
    frame_id: base_link
    joystick_device: ""           # e.g. /dev/input/js0 to read the pad without the joy driver
    start_episode_service: /enavi_recorder/start_episode
    stop_episode_service: /enavi_recorder/stop_episode
    policy_enable_service: /enavi_policy_node/enable
    diagnostics_period_s: 1.0
