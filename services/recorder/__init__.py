"""Recorder service: writes all bus traffic of a robot to an MCAP file."""
