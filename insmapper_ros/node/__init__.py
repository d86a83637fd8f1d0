"""The rclpy shell of the mapper: node, parameters, diagnostics, replay and recording.

Only the modules that say so import ``rclpy``; ``worker`` and ``params`` are ROS-free.
"""
