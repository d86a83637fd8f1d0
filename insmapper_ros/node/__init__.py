"""The rclpy shell of the mapper: node, parameters, diagnostics, replay and recording.

``node``, ``main``, ``replay`` and ``record`` import ``rclpy`` (``demo`` only when it runs the
node); the adapter tables beside them are ROS-free: ``params``, ``diagnostics``,
``calibration``, ``model_loader``, ``replay_peer`` and ``errors``. The ROS-free live pipeline
they drive is :mod:`insmapper_ros.online`.
"""
