"""Camera sources for the robot profile: the virtual camera and OpenCV video (RGB only)."""
