# One synchronized observation: an RGB frame (the anchor), the events of its window as a
# two-channel polarity histogram, and the robot's executed action over the same window.
# enavi-sync-node publishes it on /enavi/observation; enavi-convert writes the same values, row by
# row, into an episode's HDF5 file.

# How the event window was found (sync_mode).
uint8 SYNC_TRIGGER = 0       # window (start, end] runs between consecutive trigger edges in the event stream
uint8 SYNC_HOST_TIME = 1     # no trigger edges: frame host stamps mapped to sensor time through the clock map
uint8 SYNC_FIXED_WINDOW = 2  # fixed-duration window that ends at the frame's trigger edge

std_msgs/Header header       # stamp: host time of the RGB frame; frame_id: the event camera's optical frame
uint64 frame_index           # index of the frame in its episode (offline) or since the node started (online)
uint8 sync_mode              # one of SYNC_* above
int64 window_start_us        # event window start on the sensor clock, microseconds, exclusive
int64 window_end_us          # event window end on the sensor clock, microseconds, inclusive
uint64 event_count           # CD events inside the window and inside the sensor, before any clipping

sensor_msgs/Image rgb        # rgb8, warped into the event camera frame at the output size (default 320x180)
bool rgb_calibrated          # true: warped with the calibrated RGB->event homography; false: only scaled
sensor_msgs/Image events     # 16UC2 at the output size: per-pixel event counts, channel 0 ON, channel 1 OFF, clipped at 65535

geometry_msgs/Twist action   # odometry twist averaged over the window: linear.x in m/s, angular.z in rad/s
bool action_known            # false when no odometry sample could be assigned to the window (action is then zero)
geometry_msgs/Twist command  # velocity command averaged over the same window (second label)
bool command_known           # false when no command fell in the window (command is then zero)
