# catavs_msgs/msg/ControllerStatus: the controller's state after each features message
# (catavs.ControllerStatus).
std_msgs/Header header   # stamp: simulation time of the step
uint32 step              # control step index, from 0
string phase             # "teach" or "run"
string mode              # "teach", "servo", "hold" or "stopped"
float64 error_norm       # |s - s_star|
float64 gain             # the gain lambda of this step
bool converged           # the error stayed below tolerance for the convergence window
string status            # e.g. "running", or why the controller stopped
