# Health of enavi-recorder and of the streams it records, published at 1 Hz on ~/status
# (reliable, transient_local: a late subscriber gets the newest one at once).

std_msgs/Header header               # stamp: host time the status was computed
bool recording                       # true while an episode is open
string episode_name                  # name of the open (or last) episode; empty before the first
string episode_path                  # folder of the episode's bag
float64 episode_duration_s           # host time since the episode started
uint64 bytes_written                 # serialized bytes handed to the bag writer in this episode
float64 write_rate_bytes_per_s       # over the last status period
uint64 disk_free_bytes               # free space on the filesystem holding the output folder
TopicStatus[] topics                 # one entry per configured topic

float64 trigger_rate_hz              # rising trigger edges per second over the last status period
float64 expected_trigger_rate_hz     # the configured camera trigger rate (30 Hz on the robot)
uint64 trigger_edges_rising          # rising edges seen in this episode
uint64 trigger_edges_falling         # falling edges seen in this episode
uint64 frames_without_trigger        # RGB frames no rising edge could be matched to
uint64 triggers_without_frame        # rising edges no RGB frame arrived for
uint64 event_packet_seq_gaps         # EventPackets missing according to their seq numbers
uint64 corrupt_event_packets         # EventPackets the decoder could not use (wrong encoding, bad bytes)

bool healthy                         # false while any warning below holds
string[] warnings                    # one line per current problem, e.g. "no trigger edges for 2.0 s"
