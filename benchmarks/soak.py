"""Soak: a long looped replay through insmapper_node with faults injected at random (issue 14).

Starts ``insmapper_node`` as its own process, as ``insmapper demo`` does (the bundled checkpoint
of ``--model-preset``, fresh weights only where none is bundled, one model thread), but on the
wall clock rather than sim time, and replays the camera topics of ``--bag`` into it over DDS at
the bag's rate, over and over. Each loop's stamps are shifted past the previous loop's, so the
stream only moves forward, as a vehicle's does. ``/tf_static`` is published once, latched.

Each camera image is, with probability ``--fault-rate``, replaced by one fault on that camera
(kinds drawn uniformly; the kind the node counts it as in brackets):

- ``corrupt_jpeg``: every byte after the JPEG start marker flipped (``decode``);
- ``jpeg_bomb``: the frame header edited to claim 30000 x 30000 (``size``);
- ``future_stamp``: stamped 100 s ahead (``stamp``);
- ``zero_stamp``: stamped 0, an unset header (``stamp``);
- ``bad_camera_info``: the CameraInfo sent just before the image has fx = 1e-300
  (``camera_info``; the node counts it on arrival and again for each set it spoils, until the
  next good CameraInfo, half a second later).

Per window of ``--window-min`` it reports: complete sets published (those with a fault
included), outputs received, clean sets lost (no output), the node's drops (latest-wins) and
skips (bad input), faults injected and faults the node counted per kind (deltas of the
``fault/<kind>/<camera>`` counters on ``/diagnostics``), latency p50 / p95 from the set's last
image published to its output received and the node's own ``processing_time_ms`` (last image
received -> output published), and the node's RSS (``VmRSS`` from ``/proc``) at the window's end
and its peak in the window. A window's row is printed ``GRACE_S`` after it ends (its sets'
outputs have arrived by then), with a progress line every ``PROGRESS_S`` in between.

    python benchmarks/soak.py [--duration-min 60] [--window-min 5] [--seed 0] \
        [--fault-rate 0.01] [--bag bags/sample_nuscenes] [--out soak.json|soak.csv]

Exit status: 0, or 1 when the node died or no output arrived for longer than ``--stall-s``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

# benchmarks/hostile_inputs.py and benchmarks/soak_windows.py, beside this file
from hostile_inputs import jpeg_bomb, vm_kib
from soak_windows import (
    NodeCounters,
    Received,
    SentSet,
    choose_fault,
    corrupt_jpeg,
    node_counters,
    summary,
    table,
    window_row,
)

from insmapper_ros.bags import bag_topics, iter_serialized
from insmapper_ros.node.demo import DEFAULT_BAG, NODE_NAME, stop_node
from insmapper_ros.online.sync import DEFAULT_SLOP_S, SyncConfig, Synchronizer
from insmapper_ros.rig import default_camera_order
from insmapper_ros.topics import (
    TF_STATIC_TOPIC,
    camera_info_topic,
    image_cameras,
    image_topic,
)

FUTURE_S = 100
# A window's row waits this long after its end, so outputs of its last sets can arrive.
GRACE_S = 15.0
PROGRESS_S = 60.0
RSS_PERIOD_S = 5.0
S = 1_000_000_000


# -- the ROS side --------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class BagMessage:
    """An image or CameraInfo message of the bag: topic, camera, times in ns, CDR bytes."""

    topic: str
    camera: str
    is_image: bool
    log_ns: int
    stamp_ns: int
    raw: bytes


def load_bag(bag: Path, cameras: tuple[str, ...]) -> tuple[list[BagMessage], bytes, int]:
    """The images and CameraInfos of ``cameras`` in log order, the first /tf_static, loop length.

    Returns:
        (messages, /tf_static CDR bytes, loop length in ns: the stamp span of the messages plus
        the reference camera's median frame period, so the next loop follows on).

    Raises:
        SystemExit: naming what the bag lacks.
    """
    from msg_conversions.time import stamp_to_ns
    from msg_conversions.types import rosbags_types

    store = rosbags_types().typestore
    wanted = {image_topic(c): c for c in cameras} | {camera_info_topic(c): c for c in cameras}
    messages, tf_static = [], None
    for topic, msgtype, log_ns, raw in iter_serialized(bag, [*wanted, TF_STATIC_TOPIC]):
        if topic == TF_STATIC_TOPIC:
            tf_static = tf_static or raw
            continue
        stamp_ns = stamp_to_ns(store.deserialize_cdr(raw, msgtype).header.stamp)
        messages.append(BagMessage(topic, wanted[topic], topic == image_topic(wanted[topic]),
                                   log_ns, stamp_ns, raw))
    lacking = sorted(set(wanted) - {m.topic for m in messages})
    if tf_static is None or lacking:
        raise SystemExit(f'bag {str(bag)!r} lacks {lacking or [TF_STATIC_TOPIC]}')
    reference = [m.stamp_ns for m in messages if m.is_image and m.camera == cameras[0]]
    period_ns = int(np.median(np.diff(reference))) if len(reference) > 1 else S
    stamps = [m.stamp_ns for m in messages]
    return messages, tf_static, max(stamps) - min(stamps) + period_ns


class Feeder:
    """Publishes the camera topics and /tf_static; collects outputs and the node's diagnostics.

    Args:
        cameras: the cameras to publish.
    """

    def __init__(self, cameras: tuple[str, ...]) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        from msg_conversions.types import rclpy_types

        self.rclpy = rclpy
        self.types = t = rclpy_types()
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('insmapper_soak', context=self.context)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.image_cls = t.msg('sensor_msgs/msg/CompressedImage')
        self.info_cls = t.msg('sensor_msgs/msg/CameraInfo')
        self.publishers = {}
        for camera in cameras:
            self.publishers[image_topic(camera)] = self.node.create_publisher(
                self.image_cls, image_topic(camera), reliable)
            self.publishers[camera_info_topic(camera)] = self.node.create_publisher(
                self.info_cls, camera_info_topic(camera), reliable)
        self.tf_static = self.node.create_publisher(t.msg('tf2_msgs/msg/TFMessage'),
                                                    TF_STATIC_TOPIC, latched)
        self.lock = threading.Lock()
        self.outputs: list[Received] = []
        self.diagnostics: dict[str, str] = {}
        self.node.create_subscription(t.msg('insmapper_msgs/msg/MapElementArray'),
                                      f'/{NODE_NAME}/map_elements', self._on_output,
                                      QoSProfile(depth=100,
                                                 reliability=ReliabilityPolicy.RELIABLE))
        self.node.create_subscription(t.msg('diagnostic_msgs/msg/DiagnosticArray'),
                                      '/diagnostics', self._on_diagnostics, 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_output(self, msg) -> None:
        from msg_conversions.time import stamp_to_ns
        received = Received(stamp_to_ns(msg.header.stamp), time.monotonic(),
                            float(msg.processing_time_ms))
        with self.lock:
            self.outputs.append(received)

    def _on_diagnostics(self, msg) -> None:
        values = {kv.key: kv.value for status in msg.status
                  if status.name.startswith(NODE_NAME) for kv in status.values}
        with self.lock:
            self.diagnostics.update(values)

    def counters(self) -> NodeCounters:
        """The node's counters from its latest /diagnostics."""
        with self.lock:
            return node_counters(dict(self.diagnostics))

    def received(self) -> list[Received]:
        """The outputs so far."""
        with self.lock:
            return list(self.outputs)

    def subscribed(self) -> bool:
        """True once every camera topic has a subscriber."""
        return all(p.get_subscription_count() > 0 for p in self.publishers.values())

    def publish(self, message: BagMessage, stamp_ns: int, fault: str | None) -> None:
        """Publish ``message`` stamped ``stamp_ns``, with ``fault`` (an image's) applied."""
        from rclpy.serialization import deserialize_message

        from msg_conversions.time import ns_to_stamp

        cls = self.image_cls if message.is_image else self.info_cls
        msg = deserialize_message(message.raw, cls)
        msg.header.stamp = ns_to_stamp(stamp_ns, self.types)
        if fault == 'corrupt_jpeg':
            msg.data = corrupt_jpeg(bytes(msg.data))
        elif fault == 'jpeg_bomb':
            msg.data = jpeg_bomb(bytes(msg.data))
        elif fault == 'future_stamp':
            msg.header.stamp = ns_to_stamp(stamp_ns + FUTURE_S * S, self.types)
        elif fault == 'zero_stamp':
            msg.header.stamp = ns_to_stamp(0, self.types)
        elif fault == 'bad_camera_info':
            msg.k[0] = 1e-300
        self.publishers[message.topic].publish(msg)

    def close(self) -> None:
        """Stop spinning and leave the graph."""
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


class Soak:
    """One run: streams the bag in loops, injects faults, samples the node, closes windows.

    Args:
        args: the command line.
        node: the node's process.
        feeder: the publishing side.
        cameras: the cameras of a set, reference first.
    """

    def __init__(self, args: argparse.Namespace, node: subprocess.Popen, feeder: Feeder,
                 cameras: tuple[str, ...]) -> None:
        self.args, self.node, self.feeder = args, node, feeder
        self.rng = random.Random(args.seed)
        self.sync = Synchronizer(SyncConfig(cameras, DEFAULT_SLOP_S))
        self.window_s = args.window_min * 60
        self.duration_s = args.duration_min * 60
        self.sets: list[SentSet] = []
        self.injected: list[tuple[float, str]] = []
        self.faulty: set[tuple[str, int]] = set()
        self.rss_kib: list[tuple[float, int]] = []
        self.snapshots = [feeder.counters()]  # at each window start
        self.rows: list[dict] = []
        self.last_info: dict[str, BagMessage] = {}
        self.died = ''
        self.t0 = self.next_rss = self.next_progress = 0.0

    def now(self) -> float:
        """Seconds since the stream started."""
        return time.monotonic() - self.t0

    def outputs(self) -> list[Received]:
        """The outputs so far, received times in seconds since the stream started."""
        return [dataclasses.replace(o, received_s=o.received_s - self.t0)
                for o in self.feeder.received()]

    def run(self, messages: list[BagMessage], loop_ns: int) -> None:
        """Stream until ``--duration-min`` passed or the node died, then wait ``GRACE_S``."""
        self.t0 = time.monotonic()
        loop = 0
        while self.stream(messages, loop * loop_ns):
            loop += 1
        stream_end = min(self.now(), self.duration_s)
        while not self.died and self.now() < stream_end + GRACE_S:
            self.housekeeping()
            time.sleep(0.05)
        self.close_windows(stream_end, final=True)

    def stream(self, messages: list[BagMessage], shift_ns: int) -> bool:
        """One loop of the bag, stamps and pace shifted by ``shift_ns``.

        Returns:
            False once the duration passed or the node died, True after the whole loop.
        """
        first_log = messages[0].log_ns
        for message in messages:
            due = (shift_ns + message.log_ns - first_log) / S
            while self.now() < due and not self.died:
                self.housekeeping()
                time.sleep(min(0.02, max(0.0, due - self.now())))
            if self.died or self.now() >= self.duration_s:
                return False
            self.send(message, message.stamp_ns + shift_ns)
        return True

    def send(self, message: BagMessage, stamp_ns: int) -> None:
        """Publish one message, an image maybe with a fault; note the sets it completes."""
        if not message.is_image:
            self.last_info[message.camera] = message
            self.feeder.publish(message, stamp_ns, None)
            return
        fault = choose_fault(self.rng, self.args.fault_rate)
        if fault is not None:
            self.injected.append((self.now(), fault))
            self.faulty.add((message.camera, stamp_ns))
        if fault == 'bad_camera_info':
            self.feeder.publish(self.last_info[message.camera], stamp_ns, fault)
            fault = None
        self.feeder.publish(message, stamp_ns, fault)
        synced = self.sync.add(message.camera, stamp_ns, None, time.monotonic_ns())
        if synced is not None:
            faulty = any(key in self.faulty for key in zip(synced.cameras, synced.stamps_ns,
                                                           strict=True))
            self.sets.append(SentSet(synced.stamp_ns, self.now(), faulty))
            self.faulty = {key for key in self.faulty if key[1] > synced.stamp_ns}

    def housekeeping(self) -> None:
        """Sample RSS, snapshot counters at window starts, close windows, print progress."""
        now = self.now()
        if self.node.poll() is not None:
            self.died = f'the node exited with status {self.node.returncode} at {now / 60:.1f} min'
            print(self.died, flush=True)
            return
        if now >= self.next_rss:
            self.rss_kib.append((now, vm_kib(self.node.pid, 'VmRSS')))
            self.next_rss += RSS_PERIOD_S
        if now >= len(self.snapshots) * self.window_s and now < self.duration_s:
            self.snapshots.append(self.feeder.counters())
        self.close_windows(now - GRACE_S)
        if now >= self.next_progress:
            self.next_progress += PROGRESS_S
            self.progress(now)

    def progress(self, now: float) -> None:
        """One line: time, sets, outputs, faults, RSS, the latest output's node latency."""
        outputs = self.outputs()
        last = f'{outputs[-1].node_ms:.0f} ms' if outputs else 'n/a'
        rss = f'{self.rss_kib[-1][1] / 1024:.0f} MiB' if self.rss_kib else 'n/a'
        print(f'[{now / 60:5.1f} min] sets {len(self.sets)}, outputs {len(outputs)}, faults '
              f'injected {len(self.injected)}, node RSS {rss}, last node latency {last}',
              flush=True)

    def close_windows(self, until_s: float, final: bool = False) -> None:
        """Compute and print the rows of the windows that ended by ``until_s``.

        With ``final``, also the partial window ending at ``until_s`` (the stream's end), its
        end counters taken now.
        """
        while True:
            index = len(self.rows)
            start, end = index * self.window_s, (index + 1) * self.window_s
            if end > until_s or index + 1 >= len(self.snapshots):
                if not (final and start < until_s):
                    return
                end = until_s
                self.snapshots[index + 1:] = [self.feeder.counters()]
            row = window_row(index, start, end, self.sets, self.outputs(),
                             self.injected, self.snapshots[index], self.snapshots[index + 1],
                             self.rss_kib)
            self.rows.append(row)
            print(table([row]).splitlines()[-1], flush=True)


# -- running it ----------------------------------------------------------------------------------

def start_node(args: argparse.Namespace, cameras: tuple[str, ...], env: dict[str, str],
               log_path: Path) -> subprocess.Popen:
    """``insmapper_node`` with the bundled checkpoint of ``--model-preset``, one model thread."""
    params = {'model.checkpoint': "''", 'model.preset': args.model_preset,
              'model.device': 'auto', 'model.threads': '1',
              'cameras': '[' + ','.join(cameras) + ']'}
    cmd = [sys.executable, '-m', 'insmapper_ros.node.main', '--ros-args']
    for key, value in params.items():
        cmd += ['-p', f'{key}:={value}']
    with log_path.open('w') as log:
        return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)


def wait_subscribed(feeder: Feeder, node: subprocess.Popen, timeout_s: float) -> str:
    """Wait for the node's subscriptions; returns why it failed ('' when they are there)."""
    deadline = time.monotonic() + timeout_s
    while not feeder.subscribed():
        if node.poll() is not None:
            return f'the node exited with status {node.returncode} before subscribing'
        if time.monotonic() > deadline:
            return f'the node did not subscribe to the camera topics within {timeout_s:g} s'
        time.sleep(0.1)
    return ''


def write_out(path: Path, args: argparse.Namespace, rows: list[dict], lines: list[str]) -> None:
    """The windows as CSV (``.csv``) or JSON with the settings and the summary."""
    if path.suffix == '.csv':
        with path.open('w', newline='') as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ['window'])
            writer.writeheader()
            writer.writerows(rows)
        return
    settings = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    path.write_text(json.dumps({'settings': settings, 'windows': rows, 'summary': lines},
                               indent=1) + '\n')


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line (see the module docstring)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--duration-min', type=float, default=60.0, help='length of the stream')
    p.add_argument('--window-min', type=float, default=5.0, help='length of a reported window')
    p.add_argument('--seed', type=int, default=0, help='seed of the fault draws')
    p.add_argument('--fault-rate', type=float, default=0.01,
                   help='probability that an image carries a fault (default 0.01)')
    p.add_argument('--bag', type=Path, default=DEFAULT_BAG, help='bag to loop')
    p.add_argument('--cameras', nargs='+', help='cameras to publish (default: the bag\'s)')
    p.add_argument('--model-preset', default='small_lite',
                   help='preset whose bundled checkpoint the node loads (default small_lite)')
    p.add_argument('--stall-s', type=float, default=30.0,
                   help='fail when no output arrives for this long (default 30)')
    p.add_argument('--out', type=Path, help='write the windows here (.json or .csv)')
    p.add_argument('--node-log', type=Path, default=Path('soak_node.log'),
                   help="the node's log (default soak_node.log)")
    args = p.parse_args(argv)
    for name in ('duration_min', 'window_min', 'stall_s'):
        if not getattr(args, name) > 0:
            p.error(f'--{name.replace("_", "-")} must be > 0, got {getattr(args, name)!r}')
    if not 0.0 <= args.fault_rate <= 1.0:
        p.error(f'--fault-rate must be in [0, 1], got {args.fault_rate!r}')
    return args


def main(argv: list[str] | None = None) -> int:
    """Run the soak; returns the exit status."""
    args = parse_args(argv)
    present = set(image_cameras(bag_topics(args.bag)).values())
    cameras = tuple(args.cameras) if args.cameras else tuple(default_camera_order(present))
    messages, tf_static, loop_ns = load_bag(args.bag, cameras)
    os.environ.update(ROS_DOMAIN_ID=str(random.randint(1, 99)),
                      ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env = dict(os.environ, OMP_NUM_THREADS='1', PYTHONUNBUFFERED='1')
    node = start_node(args, cameras, env, args.node_log)
    feeder = Feeder(cameras)
    soak = Soak(args, node, feeder, cameras)
    try:
        soak.died = wait_subscribed(feeder, node, timeout_s=300.0)
        if not soak.died:
            from rclpy.serialization import deserialize_message
            feeder.tf_static.publish(deserialize_message(tf_static, feeder.tf_static.msg_type))
            print(f'node {node.pid} subscribed; streaming {len(cameras)} cameras of '
                  f'{args.bag} in loops of {loop_ns / S:.1f} s for {args.duration_min:g} min, '
                  f'fault rate {args.fault_rate:g} per image, seed {args.seed}', flush=True)
            print(table([]), flush=True)
            soak.run(messages, loop_ns)
    except KeyboardInterrupt:
        soak.close_windows(min(soak.now(), soak.duration_s), final=True)
    finally:
        outputs = soak.outputs()
        feeder.close()
        status = stop_node(node)
    lines, failed = summary(soak.rows, outputs, soak.died, args.stall_s)
    print(f'\n{table(soak.rows)}\n' + '\n'.join(lines) + f'\nnode exit status {status}; '
          f'its log: {args.node_log}', flush=True)
    if args.out is not None:
        write_out(args.out, args, soak.rows, lines)
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
