"""Entry point of ``insmapper_node`` (``ros2 run insmapper_ros insmapper_node``).

Jazzy shutdown pattern: ``try`` / ``except (KeyboardInterrupt, ExternalShutdownException)`` /
``finally`` with ``destroy_node()`` and ``rclpy.try_shutdown()``; rclpy's default signal
handlers turn SIGINT and SIGTERM into a clean shutdown. Once shutdown has begun, a second SIGINT
or SIGTERM (a double Ctrl-C) only logs: the node still waits for a running inference, so the
signal can neither raise ``KeyboardInterrupt`` inside the clean-up nor end the process while the
inference thread is inside torch (which aborted it, issue 14 item 7). A node that cannot start
(bad parameter, calibration file, model) logs one line and exits with status 1, without a
traceback.
"""

from __future__ import annotations

import signal
import sys
import time
from types import FrameType

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from insmapper_ros.node.errors import NodeStartError


def _log_further_signals(logger_name: str) -> None:
    """From now on SIGINT and SIGTERM only print that shutdown is under way.

    Printed to stderr in the node log's format rather than logged: the context is shut down, so
    rclpy's logger would also fail to publish to ``/rosout`` and say so.
    """
    def handler(signum: int, frame: FrameType | None) -> None:
        print(f'[WARN] [{time.time():.9f}] [{logger_name}]: {signal.Signals(signum).name} '
              'again: already shutting down, waiting for the running inference to finish',
              file=sys.stderr, flush=True)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)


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
        _log_further_signals(NODE_NAME)
        executor.shutdown(timeout_sec=5.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())
