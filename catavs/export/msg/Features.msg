# catavs_msgs/msg/Features: the controller's visual features of one step (catavs.Features).
# s = (B3, B4) per line (Hadj-Abdelkader et al. 2008, eq. (5)); s[2i], s[2i+1] are line i's.
std_msgs/Header header   # stamp: simulation time of the step; frame_id: camera
uint32 step              # control step index, from 0
float64[] s              # current features, 2 per line
float64[] s_star         # desired features, same layout
float64[] error          # s - s_star
float64 error_norm       # |s - s_star|
bool[] valid             # per line: measured this step
string phase             # "teach" (s* being taught) or "run"
