"""Record the node's outputs to a new MCAP bag (``insmapper record OUT``).

Subscribes to ``/<node>/map_elements``, ``/<node>/markers`` and ``/diagnostics`` with raw
(serialized) subscriptions and writes the CDR bytes unchanged through
:class:`insmapper_ros.bags.BagWriter`; the log time is the recorder's clock at receipt (sim time
under ``use_sim_time``, which the replay uses so the outputs share the input bag's timeline).

``insmapper record`` writes the bag in place and puts what it received on disk every
``--flush-period-s`` (a steady-clock timer, so a quiet topic is flushed too): a ``kill -9``
loses at most that last period, and ``insmapper bag-recover OUT`` makes the rest readable. The
replay's ``--record`` writes atomically instead (:class:`Recorder` ``atomic=True``): a replay
that fails leaves no partial recording under the final name.
"""

from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy

from insmapper_ros.bags import BagWriter
from insmapper_ros.errors import DataError
from msg_conversions.types import rclpy_types

DEFAULT_NODE = 'insmapper_node'


def output_topics(node_name: str = DEFAULT_NODE) -> dict[str, str]:
    """Topic -> message type of the node's outputs."""
    return {
        f'/{node_name}/map_elements': 'insmapper_msgs/msg/MapElementArray',
        f'/{node_name}/markers': 'visualization_msgs/msg/MarkerArray',
        '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    }


class Recorder(Node):
    """A node writing every message of ``topics`` to a bag at ``path``.

    Args:
        path: new bag directory (must not exist unless ``overwrite``).
        topics: topic -> message type.
        overwrite: replace an existing bag.
        use_sim_time: stamp log times with ``/clock``.
        atomic: write under a temporary name, moved into place by :meth:`close` and removed
            by :meth:`discard` (``BagWriter(atomic=True)``); False writes in place.
        flush_period_s: how often what was received goes to disk (steady clock; 0: only
            when a chunk fills).
        **kwargs: passed to :class:`rclpy.node.Node` (e.g. ``context``).

    Raises:
        DataError: when the bag exists and ``overwrite`` is False.
    """

    def __init__(self, path: str | Path, topics: dict[str, str], overwrite: bool = False,
                 use_sim_time: bool = False, atomic: bool = True, flush_period_s: float = 1.0,
                 **kwargs) -> None:
        super().__init__('insmapper_recorder', parameter_overrides=[
            Parameter('use_sim_time', value=use_sim_time)], **kwargs)
        self._writer: BagWriter | None = BagWriter(path, overwrite=overwrite, atomic=atomic,
                                                   flush_period_s=flush_period_s)
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        types = rclpy_types()
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        for topic, msgtype in topics.items():
            self._writer.add_topic(topic, msgtype, 'reliable')
            self.counts[topic] = 0
            self.create_subscription(types.msg(msgtype), topic, self._callback(topic), qos,
                                     raw=True)
        if flush_period_s > 0:
            self.create_timer(flush_period_s, self._flush,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _callback(self, topic: str):
        def callback(data: bytes) -> None:
            log_time_ns = self.get_clock().now().nanoseconds
            with self._lock:
                if self._writer is None:
                    return
                self._writer.write_serialized(topic, log_time_ns, data)
                self.counts[topic] += 1
        return callback

    def _flush(self) -> None:
        with self._lock:
            if self._writer is not None:
                self._writer.flush()

    def close(self) -> None:
        """Finish the bag (an atomic one moves into place); later messages are ignored."""
        with self._lock:
            if self._writer is not None:
                self._writer.close()
                self._writer = None

    def discard(self) -> None:
        """Abandon the recording: an atomic bag is removed, an in-place one is finished."""
        with self._lock:
            if self._writer is not None:
                self._writer.discard()
                self._writer = None


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='insmapper record', description=__doc__.splitlines()[0])
    parser.add_argument('out', type=Path, help='new bag directory')
    parser.add_argument('--node-name', default=DEFAULT_NODE, help='name of the mapper node')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing bag')
    parser.add_argument('--use-sim-time', action='store_true', help='log times from /clock')
    parser.add_argument('--flush-period-s', type=float, default=1.0,
                        help='put what was received on disk this often (default 1.0); a kill '
                             'loses at most this much')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Record until SIGINT / SIGTERM; returns the exit status."""
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    rclpy.init(args=['insmapper_record'])
    recorder = None
    executor = SingleThreadedExecutor()  # shut down explicitly, as in node.main
    try:
        recorder = Recorder(args.out, output_topics(args.node_name), args.overwrite,
                            args.use_sim_time, atomic=False,
                            flush_period_s=args.flush_period_s)
        recorder.get_logger().info(f'recording {sorted(recorder.counts)} to {args.out}')
        executor.add_node(recorder)
        executor.spin()
    except DataError as err:
        print(f'insmapper record: {err}', file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown(timeout_sec=5.0)
        if recorder is not None:
            recorder.close()
            print(f'recorded {recorder.counts} to {args.out}')
            recorder.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
