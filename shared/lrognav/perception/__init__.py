"""Perception: RGB(-D) to per-pixel category labels (ground truth with errors, or networks)."""
