"""Rendering camera images of a world: ground texture, paint, sky, obstacles, noise (ROS-free)."""
