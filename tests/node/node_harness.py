"""The node tests' shared set-up: an in-process ROS graph around InsMapperNode, and processes.

:class:`Harness` is a peer that feeds frames to an in-process node and collects its outputs;
each harness owns its own rclpy context on a random ROS_DOMAIN_ID, localhost only. The process
tests start ``insmapper_node`` with :func:`write_params` and :func:`start_node` (their
environment is the ``ros_env`` fixture of tests/node/conftest.py) and end it with :func:`stop`.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from insmapper_ros.map_element import MapElement
from insmapper_ros.node.diagnostics import values_of
from insmapper_ros.node.model_loader import LoadedPredictor
from insmapper_ros.node.node import InsMapperNode
from msg_conversions.camera_info import Intrinsics, intrinsics_to_camera_info_msg
from msg_conversions.image import rgb_to_compressed_msg
from msg_conversions.time import stamp_to_ns
from msg_conversions.transform import matrix_to_transform_stamped, transforms_to_tf_message
from msg_conversions.types import rclpy_types

CAMS = ('cam_front', 'cam_back')
TINY_MODEL = Path(__file__).with_name('tiny_model.yaml')
OK, WARN = b'\x00', b'\x01'  # DiagnosticStatus levels as rclpy holds them
W, H = 32, 24
K = np.array([[20.0, 0, 16], [0, 20.0, 12], [0, 0, 1]])
T0 = 1_700_000_000_000_000_000
PERIOD_NS = 100_000_000


class FakePredictor:
    """Returns one divider whose second point encodes the call index; optional delay."""

    def __init__(self, delay_s: float = 0.0) -> None:
        self.delay_s = delay_s
        self.calls = 0

    def predict(self, images, intrinsics, base_from_optical, score_threshold, max_elements):
        assert len(images) == len(intrinsics) == len(base_from_optical)
        time.sleep(self.delay_s)
        self.calls += 1
        points = np.array([[0.0, 0.0], [1.0, float(self.calls)], [2.0, 0.5]])
        return [MapElement(category=0, points_m=points, score=0.9),
                MapElement(category=2, points_m=points[::-1].copy(), score=0.8)]


def _set_env() -> None:
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


class Harness:
    """The node under test plus a peer node, spun by one executor on a thread.

    A context manager: ``with Harness(FakePredictor()) as h:`` closes it at the end.
    """

    def __init__(self, predictor: FakePredictor, params: dict | None = None) -> None:
        _set_env()
        self.types = rclpy_types()
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=random.randint(1, 99))
        overrides = [Parameter(k, value=v) for k, v in {
            'cameras': list(CAMS), 'diagnostics.period_s': 0.2, **(params or {})}.items()]
        self.node = InsMapperNode(
            predictor_factory=lambda p: LoadedPredictor(predictor, 'fake predictor', 'cpu', 0.0),
            context=self.context, parameter_overrides=overrides)
        self.peer = Node('peer', context=self.context)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        t = self.types
        self.image_pubs = {c: self.peer.create_publisher(
            t.msg('sensor_msgs/msg/CompressedImage'), f'/cameras/{c}/image_rect/compressed',
            reliable) for c in CAMS}
        self.raw_pubs = {c: self.peer.create_publisher(
            t.msg('sensor_msgs/msg/Image'), f'/cameras/{c}/image_rect', reliable) for c in CAMS}
        self.info_pubs = {c: self.peer.create_publisher(
            t.msg('sensor_msgs/msg/CameraInfo'), f'/cameras/{c}/camera_info', reliable)
            for c in CAMS}
        self.tf_pub = self.peer.create_publisher(t.msg('tf2_msgs/msg/TFMessage'), '/tf_static',
                                                 latched)
        self.lock = threading.Lock()
        self.outputs: list = []
        self.markers: list = []
        self.diagnostics: list = []
        self.peer.create_subscription(t.msg('insmapper_msgs/msg/MapElementArray'),
                                      '/insmapper_node/map_elements',
                                      lambda m: self._append(self.outputs, m), reliable)
        self.peer.create_subscription(t.msg('visualization_msgs/msg/MarkerArray'),
                                      '/insmapper_node/markers',
                                      lambda m: self._append(self.markers, m), reliable)
        self.peer.create_subscription(t.msg('diagnostic_msgs/msg/DiagnosticArray'),
                                      '/diagnostics',
                                      lambda m: self._append(self.diagnostics, m), 10)
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.peer)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        image_pubs = self.raw_pubs if (params or {}).get('image_transport') == 'raw' \
            else self.image_pubs
        self.wait_for(lambda: all(p.get_subscription_count() > 0 for p in image_pubs.values())
                      and self.peer.count_publishers('/insmapper_node/map_elements') > 0,
                      'discovery')

    def __enter__(self) -> Harness:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _append(self, target: list, msg) -> None:
        with self.lock:
            target.append(msg)

    def fault_count(self, key: str) -> int:
        """The node's count of fault ``key`` (e.g. ``fault/decode/cam_back``), 0 if none."""
        return self.node.health().faults.get(key, 0)

    def diagnostics_values(self, status_suffix: str, key: str) -> list[str | None]:
        """Values of ``key`` in every received status whose name ends with ``status_suffix``."""
        with self.lock:
            return [values_of(s).get(key) for d in self.diagnostics for s in d.status
                    if s.name.endswith(status_suffix)]

    def publish_tf(self, cameras=CAMS) -> None:
        transforms = [matrix_to_transform_stamped(np.eye(4), 'base_link', f'{c}_optical', T0,
                                                  self.types) for c in cameras]
        self.tf_pub.publish(transforms_to_tf_message(transforms, self.types))

    def publish_bad_tf(self, camera: str, translation_x: float) -> None:
        """Publish ``base_link <- <camera>_optical`` with translation x = ``translation_x``."""
        stamped = matrix_to_transform_stamped(np.eye(4), 'base_link', f'{camera}_optical', T0,
                                              self.types)
        stamped.transform.translation.x = translation_x
        self.tf_pub.publish(transforms_to_tf_message([stamped], self.types))

    def publish_info(self, camera: str, width: int = W, height: int = H, k=None) -> None:
        """Publish a CameraInfo; ``k`` (3, 3), possibly invalid, overrides the good K."""
        msg = intrinsics_to_camera_info_msg(K, width, height, self.types, T0, f'{camera}_optical')
        if k is not None:
            msg.k = [float(v) for v in np.asarray(k).reshape(-1)]
        self.info_pubs[camera].publish(msg)

    def image_msg(self, camera: str, stamp_ns: int, width: int = W, height: int = H):
        rgb = np.full((height, width, 3), 128, np.uint8)
        return rgb_to_compressed_msg(rgb, self.types, stamp_ns, f'{camera}_optical')

    def publish_frame(self, k: int, skip=(), replace=None) -> int:
        """Publish frame k on every camera (``replace``: camera -> message); returns its stamp."""
        stamp = T0 + k * PERIOD_NS
        for cam in CAMS:
            if cam in skip:
                continue
            msg = (replace or {}).get(cam) or self.image_msg(cam, stamp)
            if self.types.msg('sensor_msgs/msg/Image') is type(msg):
                self.raw_pubs[cam].publish(msg)
            else:
                self.image_pubs[cam].publish(msg)
        return stamp

    def has_camera_info(self, camera: str) -> bool:
        """True once the node holds a valid CameraInfo for ``camera`` (its assembler's state)."""
        return isinstance(self.node._assembler._intrinsics.get(camera), Intrinsics)

    def publish_infos(self, width: int = W, height: int = H) -> None:
        """Publish a good CameraInfo of every camera and wait until the node holds them all."""
        for cam in CAMS:
            self.publish_info(cam, width, height)
        self.wait_for(lambda: all(self.has_camera_info(c) for c in CAMS), 'camera_info')

    def setup_calibration(self) -> None:
        self.publish_tf()
        self.publish_infos()

    def output_stamps(self) -> list[int]:
        with self.lock:
            return [stamp_to_ns(m.header.stamp) for m in self.outputs]

    def wait_for(self, predicate, what: str, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return
            time.sleep(0.01)
        raise AssertionError(f'timed out after {timeout_s} s waiting for {what}')

    def wait_output(self, stamp_ns: int, timeout_s: float = 10.0) -> None:
        self.wait_for(lambda: stamp_ns in self.output_stamps(), f'output {stamp_ns}', timeout_s)

    def assert_resumes(self, k: int) -> None:
        """Publish frame ``k`` and wait for its output."""
        self.wait_output(self.publish_frame(k))

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        self.peer.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(5.0)


def write_params(path: Path, params: dict) -> Path:
    """Write ``params`` as an rcl parameters file for every node (``/**``); returns ``path``."""
    lines = ['/**:', '  ros__parameters:']
    for key, value in params.items():
        if isinstance(value, bool):
            text = 'true' if value else 'false'
        elif isinstance(value, (list, tuple)):
            text = '[' + ', '.join(value) + ']'
        elif isinstance(value, str):
            text = f"'{value}'"
        else:
            text = repr(value)
        lines.append(f'    {key}: {text}')
    path.write_text('\n'.join(lines) + '\n')
    return path


def start_node(env: dict, params_file: Path) -> subprocess.Popen:
    """``insmapper_node`` as a process with ``params_file``; stdout and stderr in one text pipe.

    With Python's fault handler on, so that a crash (once seen: SIGSEGV at SIGINT after a
    lockstep replay, under full-suite load, not reproduced alone) prints every thread's stack
    into the output the tests show.
    """
    return subprocess.Popen(
        [sys.executable, '-m', 'insmapper_ros.node.main', '--ros-args', '--params-file',
         str(params_file)], env={**env, 'PYTHONFAULTHANDLER': '1'}, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)


def stop(proc: subprocess.Popen, sig=signal.SIGINT, timeout_s: float = 30.0) -> tuple[int, str]:
    """Send ``sig`` (if still running), wait; returns the exit code and the whole output.

    Raises:
        AssertionError: when the process ignores the signal for ``timeout_s`` (it is killed).
    """
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise AssertionError(f'process ignored {sig!r}:\n{out}') from None
    return proc.returncode, out
