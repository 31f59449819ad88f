"""The embedded world: houses, rendering, motion, episodes and metrics (no Zenoh)."""
