# catavs_msgs/msg/PioneerState: the mobile robot's true state (catavs.PioneerState).
std_msgs/Header header      # stamp: simulation time of the step; frame_id: world
uint32 step                 # control step index, from 0
float64 x                   # m, world frame
float64 y                   # m, world frame
float64 theta               # rad, heading about +z
float64 distance_travelled  # m, along the path since the start
