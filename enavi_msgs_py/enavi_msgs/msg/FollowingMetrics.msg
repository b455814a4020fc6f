# How well the robot follows the person in a closed-loop run of enavi-sim-node: published on
# ~/metrics (reliable, transient_local) once per second of simulation time and once more at the end.

std_msgs/Header header            # stamp: simulation time of the update; frame_id: the map's name
string episode                    # the simulated episode's name
float64 elapsed_s                 # simulation time driven so far
float64 person_in_view_fraction   # fraction of that time with the person in the event camera's view, not occluded
float64 mean_distance_m           # mean robot-person distance while in view (NaN before the person was seen)
float64 mean_distance_error_m     # mean |distance - target_distance_m| while in view (NaN likewise)
float64 target_distance_m         # the following distance the expert keeps (the standard to judge by)
uint32 losses                     # times the person stayed out of view for at least loss_after_s
float64 loss_after_s              # how long out of view counts as a loss
uint32 collisions                 # contacts of the base with walls, furniture or the person
float64 travelled_m               # distance the base drove
float64 path_progress_fraction    # how far along the person's path the person got (0..1)
bool finished                     # true in the final message of the run
