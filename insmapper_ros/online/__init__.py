"""The ROS-free live pipeline.

Camera-set synchroniser, frame assembly, latest-wins worker and statistics; the rclpy node
(:mod:`insmapper_ros.node`) is a thin shell around these.
"""
