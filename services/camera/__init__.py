"""Camera source service: sensor/rgbd at the base odometry pose (virtual world or OpenCV RGB)."""
