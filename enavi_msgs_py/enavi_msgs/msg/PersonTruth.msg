# Ground truth of one simulated RGB frame: where the person is. Published by enavi-sim-node on
# /enavi_sim/person_truth (reliable) with each frame's image; a robot has no such topic. The
# detector+PID baseline's oracle detector reads it (enavi-policy-node, baseline_detector: oracle).

std_msgs/Header header            # stamp: the frame's image stamp, so also its SyncedObservation's; frame_id: the event camera's optical frame
bool visible                      # the person is in the event camera's view and not occluded
float64[4] bbox_event_px          # x0, y0, x1, y1 in event-sensor pixels, clipped to the sensor; NaN when not visible
uint32 event_width                # the event sensor's size, pixels (what bbox_event_px is measured on)
uint32 event_height
float64 distance_m                # person to base centre (NaN without a person)
float64 bearing_rad               # left-positive (NaN without a person)
