"""Perception service: per-pixel object labels for each camera frame."""
