# Health of one recorded topic, part of RecorderStatus.

string name                # fully qualified topic name
string type                # ROS type name, e.g. sensor_msgs/msg/Image
uint64 message_count       # messages recorded in the current episode
uint64 bytes_recorded      # serialized bytes recorded in the current episode
float64 rate_hz            # messages per second over the last status period
float64 seconds_since_last # time since the last message arrived; -1.0 before the first one
bool healthy               # false when the topic has gone quiet or its type does not match
