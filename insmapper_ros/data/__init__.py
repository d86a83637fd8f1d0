"""Data: map sources, ground truth, worlds, rendering and dataset-to-bag converters (ROS-free)."""
