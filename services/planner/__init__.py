"""Planner service: Fast-Marching local planning to the long-term goal."""
