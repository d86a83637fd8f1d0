"""Entry point of ``insmapper_node`` (``ros2 run insmapper_ros insmapper_node``).

Jazzy shutdown pattern: ``try`` / ``except (KeyboardInterrupt, ExternalShutdownException)`` /
``finally`` with ``destroy_node()`` and ``rclpy.try_shutdown()``; rclpy's default signal
handlers turn SIGINT and SIGTERM into a clean shutdown. A node that cannot start (bad parameter,
calibration file, model) logs one line and exits with status 1, without a traceback.
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from insmapper_ros.node.errors import NodeStartError


def main(argv: list[str] | None = None) -> int:
    """Run the node until shutdown; returns the exit status (0, or 1 when it cannot start).

    Args:
        argv: command line options without the program name (None: ``sys.argv``).
    """
    from insmapper_ros.node.node import NODE_NAME, InsMapperNode

    # rcl treats args[0] as the program name; ``insmapper node`` passes only the options.
    rclpy.init(args=sys.argv if argv is None else [NODE_NAME, *argv])
    node = None
    status = 0
    # An explicit executor, shut down below: the global one's SIGINT guard condition would be
    # destroyed at interpreter exit, after the context, printing an ignored exception.
    executor = SingleThreadedExecutor()
    try:
        node = InsMapperNode()
        executor.add_node(node)
        executor.spin()
    except NodeStartError as err:
        rclpy.logging.get_logger(NODE_NAME).fatal(f'cannot start: {err}')
        status = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # SIGINT / SIGTERM arrived while the node was still starting (e.g. loading the model):
        # its context is gone, so creating the rest of the node failed. That is a shutdown.
    finally:
        executor.shutdown(timeout_sec=5.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())
