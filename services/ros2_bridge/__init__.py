"""ROS 2 bridge service: the stack's topics as ROS 2 topics on rmw_zenoh, /cmd_vel back in."""
