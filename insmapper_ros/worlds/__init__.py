"""Procedural worlds: roads and junctions with their map elements (ROS-free)."""
