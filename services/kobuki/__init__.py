"""Kobuki bridge service: the robot-side process between the stack and a Kobuki base."""
