"""Simulator service: the embedded world on the bus (frames, odometry, episodes, metrics)."""
