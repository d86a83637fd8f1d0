"""Replay a bag over ROS 2 (``insmapper replay BAG``), paced or in lockstep with the node.

The player publishes each message's recorded CDR bytes unchanged (no decode / re-encode) with
the QoS the bag recorded for its topic (so ``/tf_static`` is reliable + transient local), and
``/clock`` with the log time before each message, paced by log time divided by ``--rate``.

``--lockstep`` runs the node's synchroniser (:class:`~insmapper_ros.online.sync.Synchronizer`, same
cameras and slop) over the image stamps it publishes; after the message that completes a set it
waits until the node's ``~/map_elements`` output with that set's stamp arrives, so the node
never drops a set and evaluation is deterministic. Before the first message it publishes
``/tf_static`` and every camera's first CameraInfo, so the first set never waits on them.
``--record OUT`` writes the node's outputs to a new MCAP bag (:mod:`.record`), atomically: a
replay that fails leaves no recording under ``OUT``.

Failing fast instead of waiting (issue 14 item 5; the checks live in :mod:`.replay_peer`): in
lockstep the replay first waits at most ``--discovery-timeout-s`` (20 s) for the node's
``~/map_elements`` publisher and fails naming the node when none appears; a camera topic the
node subscribes to but the bag lacks is named before the first message (a paced replay warns);
while it waits for an output it checks every
:data:`PEER_CHECK_PERIOD_S` that the node is still there (and, in ``insmapper demo``, that its
process is alive), so a node that dies ends the replay at once with its reason. A message that
does not deserialise (bad CDR) ends it with the topic and log time.

Exit status: 0, or 1 (one line on stderr) when the bag cannot be read, the node is absent or
went away, or, in lockstep, an output never came.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node, NodeNameNonExistentError
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos
from tqdm import tqdm

from insmapper_ros import topics as names
from insmapper_ros.bags import bag_topics, iter_serialized
from insmapper_ros.errors import DataError, InsMapperError
from insmapper_ros.node.diagnostics import values_of
from insmapper_ros.node.record import DEFAULT_NODE, Recorder, output_topics
from insmapper_ros.node.replay_peer import (
    PEER_CHECK_PERIOD_S,
    check_node_cameras,
    peer_check,
    wait_for_node,
    warn_missing_cameras,
)
from insmapper_ros.online.sync import DEFAULT_SLOP_S, SyncConfig, Synchronizer
from insmapper_ros.rig import default_camera_order
from insmapper_ros.topics import image_cameras
from msg_conversions.time import stamp_to_ns
from msg_conversions.types import rclpy_types, rosbags_types


@dataclass(frozen=True)
class ReplayConfig:
    """Replay settings (the command line's options).

    Attributes:
        bag: rosbag2 directory.
        rate: speed factor on log time; 0 or less publishes as fast as possible.
        lockstep: wait for the node's output (or its reported skip) after each set.
        record: new bag for the node's outputs, or None.
        node_name: the mapper node's name (its output topics are ``/<name>/...``).
        cameras: cameras of a set, reference first; None: the bag's image topics, in
            :func:`~insmapper_ros.rig.default_camera_order` (as ``bags.read_rig``).
        slop_s: the synchroniser's slop; use the node's ``sync.slop_s``.
        output_timeout_s: lockstep: longest wait for one output.
        discovery_timeout_s: longest wait for subscribers (and, in lockstep, for the node)
            before starting.
        linger_s: without lockstep, how long to keep listening after the last message.
        progress: show a progress bar on stderr.
        max_sets: stop after this many synchronised sets (None: the whole bag).
    """

    bag: Path
    rate: float = 1.0
    lockstep: bool = False
    record: Path | None = None
    node_name: str = DEFAULT_NODE
    cameras: tuple[str, ...] | None = None
    slop_s: float = DEFAULT_SLOP_S
    output_timeout_s: float = 60.0
    discovery_timeout_s: float = 20.0
    linger_s: float = 2.0
    progress: bool = True
    max_sets: int | None = None


@dataclass
class ReplaySummary:
    """What a replay did.

    Attributes:
        messages: messages published (``/clock`` not counted).
        sets: synchronised sets among them; ``set_stamps_ns`` their stamps.
        outputs: ``~/map_elements`` messages received; ``processing_ms`` their processing times.
        missing_outputs: lockstep sets without an output within the timeout.
        skipped_sets: lockstep sets the node reported skipping (bad input).
        node_dropped: the node's last reported ``sets_dropped`` ('n/a' if none seen).
        recorded: messages recorded per topic.
        wall_s: seconds from the first message to the last.
    """

    messages: int = 0
    sets: int = 0
    set_stamps_ns: list[int] = field(default_factory=list)
    outputs: int = 0
    missing_outputs: int = 0
    skipped_sets: int = 0
    node_dropped: str = 'n/a'
    recorded: dict[str, int] = field(default_factory=dict)
    processing_ms: list[float] = field(default_factory=list)
    wall_s: float = 0.0

    def lines(self) -> list[str]:
        """Human-readable summary."""
        fps = self.sets / self.wall_s if self.wall_s > 0 else 0.0
        out = [f'published {self.messages} messages, {self.sets} synchronised sets in '
               f'{self.wall_s:.1f} s ({fps:.2f} sets/s)',
               f'outputs received {self.outputs}, missing {self.missing_outputs}, '
               f'skipped by the node {self.skipped_sets}, node dropped sets '
               f'{self.node_dropped}']
        if self.processing_ms:
            ms = sorted(self.processing_ms)
            out.append(f'node processing time (last image -> publish) p50 '
                       f'{ms[len(ms) // 2]:.1f} ms, max {ms[-1]:.1f} ms')
        if self.recorded:
            out.append(f'recorded {self.recorded}')
        return out


def qos_from_bag(profiles: tuple[Qos, ...]) -> QoSProfile:
    """The QoS of a bag's recorded offered profile (reliable, depth 10 if none recorded)."""
    if not profiles:
        return QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    q = profiles[0]

    def policy(enum_type, value, default):
        # rosbags enums share the rmw values; 0 (system default) and unknowns fall back.
        number = int(getattr(value, 'value', value))
        return enum_type(number) if number in (1, 2) else default

    history = policy(HistoryPolicy, q.history, HistoryPolicy.KEEP_LAST)
    reliability = policy(ReliabilityPolicy, q.reliability, ReliabilityPolicy.RELIABLE)
    durability = policy(DurabilityPolicy, q.durability, DurabilityPolicy.VOLATILE)
    return QoSProfile(history=history, depth=max(1, int(q.depth)), reliability=reliability,
                      durability=durability)


class Player(Node):
    """Publishers for every topic of a bag plus ``/clock``; collects the node's output stamps.

    Args:
        config: replay settings.
        **kwargs: passed to :class:`rclpy.node.Node` (e.g. ``context``).
    """

    def __init__(self, config: ReplayConfig, **kwargs) -> None:
        super().__init__('insmapper_replay', **kwargs)
        self.config = config
        self.topics = bag_topics(config.bag)
        types = rclpy_types()
        self.publishers_by_topic = {
            topic: self.create_publisher(types.msg(info.msgtype), topic, qos_from_bag(info.qos))
            for topic, info in self.topics.items()}
        self.clock_pub = self.create_publisher(types.msg('rosgraph_msgs/msg/Clock'),
                                               names.CLOCK_TOPIC, 10)
        self._clock_type = types.msg('rosgraph_msgs/msg/Clock')
        self._cond = threading.Condition()
        self.output_stamps: list[int] = []
        self.processing_ms: list[float] = []
        self.last_dropped = 'n/a'
        self.node_skipped = 0
        self.node_sync_message = ''
        self.create_subscription(types.msg('insmapper_msgs/msg/MapElementArray'),
                                 f'/{config.node_name}/map_elements', self._on_output,
                                 QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        self.create_subscription(types.msg('diagnostic_msgs/msg/DiagnosticArray'),
                                 '/diagnostics', self._on_diagnostics, 10)

    def _on_output(self, msg) -> None:
        with self._cond:
            self.output_stamps.append(stamp_to_ns(msg.header.stamp))
            self.processing_ms.append(float(msg.processing_time_ms))
            self._cond.notify_all()

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if not status.name.startswith(self.config.node_name):
                continue
            if status.name.endswith('synchronisation'):
                self.node_sync_message = status.message
            values = values_of(status)
            if 'sets_dropped' in values:
                self.last_dropped = values['sets_dropped']
            if values.get('sets_skipped', '').isdigit():
                with self._cond:
                    self.node_skipped = int(values['sets_skipped'])
                    self._cond.notify_all()

    def wait_output(self, stamp_ns: int, timeout_s: float,
                    check_peer: Callable[[], None]) -> str:
        """Block until the output stamped ``stamp_ns`` arrives or the node reports a skip.

        Args:
            stamp_ns: the set's stamp.
            timeout_s: longest wait.
            check_peer: called every :data:`PEER_CHECK_PERIOD_S` while waiting; raises when
                the node is gone.

        Returns:
            ``'output'``, ``'skipped'`` (the node's ``sets_skipped`` diagnostic grew: it
            refused the set's input) or ``'timeout'``.

        Raises:
            NodeUnavailableError: from ``check_peer``.
        """
        deadline = time.monotonic() + timeout_s
        with self._cond:
            skipped_before = self.node_skipped
        while True:
            with self._cond:
                self._cond.wait_for(
                    lambda: stamp_ns in self.output_stamps or self.node_skipped > skipped_before,
                    max(0.0, min(PEER_CHECK_PERIOD_S, deadline - time.monotonic())))
                if stamp_ns in self.output_stamps:
                    return 'output'
                if self.node_skipped > skipped_before:
                    return 'skipped'
            if time.monotonic() >= deadline:
                return 'timeout'
            check_peer()

    def node_image_topics(self) -> list[str]:
        """Camera image topics the mapper node subscribes to ([] until it is discovered)."""
        try:
            pairs = self.get_subscriber_names_and_types_by_node(self.config.node_name, '/')
        except NodeNameNonExistentError:
            return []
        return sorted(image_cameras([topic for topic, _ in pairs]))

    def publish_clock(self, stamp_ns: int) -> None:
        """Publish ``/clock`` = ``stamp_ns``."""
        clock = self._clock_type()
        clock.clock.sec, clock.clock.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        self.clock_pub.publish(clock)

    def wait_discovery(self, topics: list[str], timeout_s: float,
                       check_peer: Callable[[], None] | None = None) -> list[str]:
        """Wait until each topic has a subscriber; return the topics that still have none.

        Raises:
            NodeUnavailableError: from ``check_peer``, called on each poll.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            waiting = [t for t in topics
                       if self.publishers_by_topic[t].get_subscription_count() == 0]
            if not waiting or time.monotonic() > deadline:
                return waiting
            if check_peer is not None:
                check_peer()
            time.sleep(0.05)


def _prime(player: Player, log: Callable[[str], None]) -> None:
    """Publish /tf_static and each camera's first CameraInfo ahead of the stream (lockstep)."""
    wanted = [t for t in player.topics
              if t == names.TF_STATIC_TOPIC or t.endswith('/camera_info')]
    seen: set[str] = set()
    for topic, _, _, raw in iter_serialized(player.config.bag, wanted):
        if topic in seen and topic != names.TF_STATIC_TOPIC:
            continue
        seen.add(topic)
        # No /clock here: the stream starts earlier, and /clock must never move back.
        player.publishers_by_topic[topic].publish(raw)
        if len(seen) == len(wanted):
            break
    log(f'primed {sorted(seen)}')
    time.sleep(0.5)  # let the node take them before the first image


def run_replay(config: ReplayConfig, context=None, log: Callable[[str], None] = print,
               node_gone: Callable[[], str | None] | None = None) -> ReplaySummary:
    """Replay ``config.bag``; see the module docstring.

    Args:
        config: replay settings.
        context: rclpy context (initialised by the caller).
        log: where progress lines go.
        node_gone: lockstep: returns why the node is gone (e.g. its process exited), or None
            while it runs; polled with the ROS graph check.

    Raises:
        DataError: when the bag cannot be read, a message does not deserialise, or the bag
            lacks a camera the lockstep needs.
        NodeUnavailableError: lockstep: no node appeared, or it went away.

    On an error the recording (``config.record``) is discarded; on ``KeyboardInterrupt`` it
    is finished with what arrived.
    """
    player = Player(config, context=context)
    try:
        recorder = (Recorder(config.record, output_topics(config.node_name), use_sim_time=True,
                             context=context) if config.record is not None else None)
    except BaseException:
        player.destroy_node()
        raise
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(player)
    if recorder is not None:
        executor.add_node(recorder)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    summary = ReplaySummary()
    keep_recording = False
    try:
        _run(player, config, summary, log, node_gone)
        if not config.lockstep:
            time.sleep(config.linger_s)  # outputs of the last sets
        keep_recording = True
    except KeyboardInterrupt:
        keep_recording = True  # the user stopped it: what was recorded is a complete bag
        raise
    finally:
        summary.outputs = len(player.output_stamps)
        summary.processing_ms = list(player.processing_ms)
        summary.node_dropped = player.last_dropped
        if recorder is not None:
            if keep_recording:
                time.sleep(0.2)  # outputs still in flight
                recorder.close()
            else:
                recorder.discard()
            summary.recorded = dict(recorder.counts)
        executor.shutdown(timeout_sec=2.0)
        spinner.join(2.0)
        player.destroy_node()
        if recorder is not None:
            recorder.destroy_node()
    return summary


def _set_stamp_ns(config: ReplayConfig, topic: str, msgtype: str, log_time: int, raw: bytes,
                  typestore) -> int:
    """The header stamp of an image message, or :class:`DataError` for bad CDR."""
    try:
        return stamp_to_ns(typestore.deserialize_cdr(raw, msgtype).header.stamp)
    except Exception as err:  # rosbags raises assorted errors for truncated CDR
        raise DataError(f'bag {str(config.bag)!r}: {topic} message at {log_time} does not '
                        f'deserialise as {msgtype}: {err!r}') from err


def _run(player: Player, config: ReplayConfig, summary: ReplaySummary,
         log: Callable[[str], None], node_gone: Callable[[], str | None] | None) -> None:
    cams_by_topic = image_cameras(list(player.topics))
    present = set(cams_by_topic.values())
    cameras = config.cameras or default_camera_order(present)
    if config.lockstep and (not cameras or not set(cameras) <= present):
        missing = sorted(set(cameras) - present) or ['any camera']
        raise DataError(f'bag {str(config.bag)!r} has no image topic for {missing} (it has '
                        f'{sorted(present)}); lockstep needs {list(cameras)}')
    sync = Synchronizer(SyncConfig(tuple(cameras), config.slop_s)) if cameras else None
    typestore = rosbags_types().typestore
    check_peer = peer_check(player, config, node_gone)
    if config.lockstep:
        wait_for_node(player, config, node_gone)
        check_node_cameras(player, config, check_peer, log)
        _prime(player, log)
    else:
        missing = player.wait_discovery(list(cams_by_topic), config.discovery_timeout_s)
        if missing:
            log(f'warning: no subscriber on {missing} after {config.discovery_timeout_s} s')
        if len(missing) < len(cams_by_topic):
            warn_missing_cameras(player, config, log)
    total = sum(info.count for info in player.topics.values())
    bar = tqdm(total=total, unit='msg', disable=not config.progress, file=sys.stderr)
    start_wall, first_log = time.monotonic(), None
    began = start_wall
    try:
        for topic, msgtype, log_time, raw in iter_serialized(config.bag):
            if config.max_sets is not None and summary.sets >= config.max_sets:
                break
            if first_log is None:
                first_log = log_time
            if config.rate > 0:
                delay = start_wall + (log_time - first_log) / 1e9 / config.rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            camera = cams_by_topic.get(topic)
            stamp = (_set_stamp_ns(config, topic, msgtype, log_time, raw, typestore)
                     if sync is not None and camera in sync.cameras else None)
            player.publish_clock(log_time)
            player.publishers_by_topic[topic].publish(raw)
            summary.messages += 1
            bar.update(1)
            if stamp is None:
                continue
            synced = sync.add(camera, stamp, None, time.monotonic_ns())
            if synced is None:
                continue
            summary.sets += 1
            summary.set_stamps_ns.append(synced.stamp_ns)
            if config.lockstep:
                start_wait = time.monotonic()
                result = player.wait_output(synced.stamp_ns, config.output_timeout_s,
                                            check_peer)
                # Keep the bag's pacing from racing ahead after a slow inference.
                start_wall += time.monotonic() - start_wait
                _note(result, synced.stamp_ns, config, summary, player, log)
    finally:
        bar.close()
    summary.wall_s = time.monotonic() - began


def _note(result: str, stamp_ns: int, config: ReplayConfig, summary: ReplaySummary,
          player: Player, log: Callable[[str], None]) -> None:
    """Count and report a lockstep set that got no output."""
    if result == 'skipped':
        summary.skipped_sets += 1
        log(f'warning: the node skipped set {stamp_ns} (bad input: see its log and '
            '/diagnostics)')
    elif result == 'timeout':
        summary.missing_outputs += 1
        says = f' (the node says: {player.node_sync_message})' if player.node_sync_message \
            else ''
        log(f'warning: no output for set {stamp_ns} within {config.output_timeout_s} s{says}')


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='insmapper replay', description=__doc__.splitlines()[0])
    parser.add_argument('bag', type=Path, help='rosbag2 directory (MCAP)')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='speed factor on log time; 0 = as fast as possible')
    parser.add_argument('--lockstep', action='store_true',
                        help="wait for the node's output after each synchronised set")
    parser.add_argument('--record', type=Path, help="record the node's outputs to this new bag")
    parser.add_argument('--node-name', default=DEFAULT_NODE)
    parser.add_argument('--cameras', nargs='+', help='cameras of a set (default: from the bag)')
    parser.add_argument('--slop-s', type=float, default=DEFAULT_SLOP_S)
    parser.add_argument('--timeout-s', type=float, default=60.0,
                        help='lockstep: longest wait for one output')
    parser.add_argument('--max-sets', type=int, help='stop after this many synchronised sets')
    parser.add_argument('--discovery-timeout-s', type=float, default=20.0,
                        help='longest wait for subscribers and, with --lockstep, for the node '
                             '(default 20)')
    parser.add_argument('--no-progress', action='store_true')
    return parser


def main(argv: list[str] | None = None) -> int:
    """``insmapper replay``; returns the exit status."""
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    config = ReplayConfig(bag=args.bag, rate=args.rate, lockstep=args.lockstep,
                          record=args.record, node_name=args.node_name,
                          cameras=tuple(args.cameras) if args.cameras else None,
                          slop_s=args.slop_s, output_timeout_s=args.timeout_s,
                          discovery_timeout_s=args.discovery_timeout_s,
                          progress=not args.no_progress, max_sets=args.max_sets)
    rclpy.init(args=['insmapper_replay'])
    try:
        summary = run_replay(config)
    except InsMapperError as err:
        print(f'insmapper replay: {err}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    finally:
        rclpy.try_shutdown()
    for line in summary.lines():
        print(line)
    return 1 if config.lockstep and summary.missing_outputs else 0


if __name__ == '__main__':
    sys.exit(main())
