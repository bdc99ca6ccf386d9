"""ROS 2 over Zenoh (rmw_zenoh wire format), without a ROS installation."""
