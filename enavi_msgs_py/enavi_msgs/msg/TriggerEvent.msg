# One edge of the external trigger line, found inside the EVT3 event stream (an EXT_TRIGGER word).
# enavi-recorder publishes one message per edge on ~/triggers and records them as their own topic.

std_msgs/Header header  # stamp: host time (ROS clock) of the EventPacket that carried the edge; frame_id: the event camera's
int64 sensor_time_us    # time of the edge on the event sensor's clock, microseconds, 24-bit wrap unrolled
bool rising             # true: rising edge (an RGB exposure starts); false: falling edge
uint8 channel           # EXT_TRIGGER channel id (0 is the EVK4's main trigger input)
uint64 packet_seq       # seq of the EventPacket that carried the edge
