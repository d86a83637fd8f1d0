"""Entry point of ``insmapper_node`` (``ros2 run insmapper_ros insmapper_node``).

Jazzy shutdown pattern: ``try`` / ``except (KeyboardInterrupt, ExternalShutdownException)`` /
``finally`` with ``destroy_node()`` and ``rclpy.try_shutdown()``; rclpy's default signal
handlers turn SIGINT and SIGTERM into a clean shutdown. A node that cannot start (bad parameter,
calibration file, model) logs one line and exits with status 1, without a traceback.
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException

from insmapper_ros.node.errors import NodeStartError


def main(argv: list[str] | None = None) -> int:
    """Run the node until shutdown; returns the exit status (0, or 1 when it cannot start)."""
    from insmapper_ros.node.node import NODE_NAME, InsMapperNode

    rclpy.init(args=sys.argv if argv is None else argv)
    node = None
    status = 0
    try:
        node = InsMapperNode()
        rclpy.spin(node)
    except NodeStartError as err:
        rclpy.logging.get_logger(NODE_NAME).fatal(f'cannot start: {err}')
        status = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())
