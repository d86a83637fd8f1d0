"""InsMapper for ROS 2: online vectorized HD mapping from surround cameras.

The package is a ROS-free core (model, geometry, ground truth, evaluation, rendering, data
conversion) plus, in :mod:`insmapper_ros.node`, the thin ROS 2 shell around it. Nothing outside
``insmapper_ros.node`` imports ``rclpy``.
"""

__version__ = '0.1.0'
