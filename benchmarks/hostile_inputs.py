"""Memory and recovery of a running insmapper_node under hostile input (issue 14 items 1, 2).

Starts ``insmapper_node`` as a process (preset ``small`` on two cameras, fresh weights, CPU)
and feeds it over DDS from this process at 10 Hz, 1600x900 JPEGs. Two cases after a warm-up:
four ``cam_back`` JPEG bombs (the valid JPEG with its frame header edited to claim
30000 x 30000, 2.7 GB if decoded), then four ``cam_back`` images stamped 100 s ahead. For
each it prints the node's peak RSS growth (``VmHWM`` from ``/proc``) and the time from the first
good frame after the faults to that frame's output.

    python benchmarks/hostile_inputs.py [--frames-after 30]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import random
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

CAMS = ('cam_front', 'cam_back')
W, H = 1600, 900
K = np.array([[1266.0, 0.0, 800.0], [0.0, 1266.0, 450.0], [0.0, 0.0, 1.0]])
PERIOD_NS = 100_000_000
S = 1_000_000_000


def vm_kib(pid: int, key: str) -> int:
    """A ``/proc/<pid>/status`` memory field (VmRSS, VmHWM) in KiB."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith(key + ':'):
            return int(line.split()[1])
    raise KeyError(key)


def jpeg_bomb(jpeg: bytes, width: int = 30000, height: int = 30000) -> bytes:
    data = bytearray(jpeg)
    sof = data.index(b'\xff\xc0')
    data[sof + 5:sof + 9] = height.to_bytes(2, 'big') + width.to_bytes(2, 'big')
    return bytes(data)


class Feeder:
    """Publishes images, CameraInfo and /tf_static; records output stamps with receipt times."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        from msg_conversions.image import encode_rgb
        from msg_conversions.types import rclpy_types

        self.rclpy = rclpy
        self.types = t = rclpy_types()
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('hostile_feeder', context=self.context)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.images = {c: self.node.create_publisher(
            t.msg('sensor_msgs/msg/CompressedImage'), f'/cameras/{c}/image_rect/compressed',
            reliable) for c in CAMS}
        self.infos = {c: self.node.create_publisher(
            t.msg('sensor_msgs/msg/CameraInfo'), f'/cameras/{c}/camera_info', reliable)
            for c in CAMS}
        self.tf = self.node.create_publisher(t.msg('tf2_msgs/msg/TFMessage'), '/tf_static',
                                             latched)
        self.outputs: dict[int, float] = {}
        self.lock = threading.Lock()
        self.node.create_subscription(t.msg('insmapper_msgs/msg/MapElementArray'),
                                      '/insmapper_node/map_elements', self._output, 10)
        rgb = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
        self.jpeg = encode_rgb(rgb)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _output(self, msg) -> None:
        from msg_conversions.time import stamp_to_ns
        with self.lock:
            self.outputs[stamp_to_ns(msg.header.stamp)] = time.monotonic()

    def calibration(self, stamp_ns: int) -> None:
        from msg_conversions.camera_info import intrinsics_to_camera_info_msg
        from msg_conversions.transform import (
            matrix_to_transform_stamped,
            transforms_to_tf_message,
        )
        optical = np.array([[0, 0, 1, 1.5], [-1, 0, 0, 0], [0, -1, 0, 1.6], [0, 0, 0, 1.0]])
        back = np.array([[0, 0, -1, -0.5], [1, 0, 0, 0], [0, -1, 0, 1.6], [0, 0, 0, 1.0]])
        tfs = [matrix_to_transform_stamped(m, 'base_link', f'{c}_optical', stamp_ns, self.types)
               for c, m in zip(CAMS, (optical, back), strict=True)]
        self.tf.publish(transforms_to_tf_message(tfs, self.types))
        for cam in CAMS:
            self.infos[cam].publish(intrinsics_to_camera_info_msg(
                K, W, H, self.types, stamp_ns, f'{cam}_optical'))

    def image(self, cam: str, stamp_ns: int, data: bytes | None = None) -> None:
        from msg_conversions.image import encoded_to_compressed_msg
        self.images[cam].publish(encoded_to_compressed_msg(
            data or self.jpeg, self.types, stamp_ns, f'{cam}_optical'))

    def wait_output(self, stamp_ns: int, timeout_s: float) -> float | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if stamp_ns in self.outputs:
                    return self.outputs[stamp_ns]
            time.sleep(0.01)
        return None

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def run_case(feeder: Feeder, node_pid: int, name: str, start_k: int, bad, frames_after: int
             ) -> int:
    """Publish the bad messages, then good frames; print RSS growth and resume time."""
    hwm_before = vm_kib(node_pid, 'VmHWM')
    t0 = 1_700_000_000 * S
    bad(t0 + start_k * PERIOD_NS)
    first_good = start_k + 4
    sent_at = {}
    for k in range(first_good, first_good + frames_after):
        stamp = t0 + k * PERIOD_NS
        sent_at[stamp] = time.monotonic()
        feeder.calibration(stamp)
        for cam in CAMS:
            feeder.image(cam, stamp)
        time.sleep(PERIOD_NS / S)
    time.sleep(2.0)
    with feeder.lock:
        got = sorted(s for s in feeder.outputs if s >= t0 + first_good * PERIOD_NS)
    resume = (f'{feeder.outputs[got[0]] - sent_at[t0 + first_good * PERIOD_NS]:.2f} s after the '
              f'first good frame (its own output: '
              f'{"yes" if t0 + first_good * PERIOD_NS in got else "no, a later one"})'
              if got else 'NO OUTPUT')
    growth_mib = (vm_kib(node_pid, 'VmHWM') - hwm_before) / 1024
    print(f'{name}: peak RSS growth {growth_mib:.0f} MiB (VmHWM {hwm_before / 1024:.0f} -> '
          f'{vm_kib(node_pid, "VmHWM") / 1024:.0f} MiB); output resumed {resume}; '
          f'{len(got)} outputs from {frames_after} good frames', flush=True)
    return first_good + frames_after


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--frames-after', type=int, default=30,
                        help='good frames published after the faults of each case')
    args = parser.parse_args()
    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root))
    from insmapper_ros.model.config import preset, save_config

    domain = random.randint(1, 99)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               OMP_NUM_THREADS='1', PYTHONUNBUFFERED='1')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    with tempfile.TemporaryDirectory() as tmp:
        config = preset('small')
        model = Path(tmp) / 'small2.yaml'
        save_config(config.replace(input=dataclasses.replace(config.input, num_cameras=2)),
                    model)
        params = Path(tmp) / 'params.yaml'
        params.write_text('/**:\n  ros__parameters:\n    cameras: [cam_front, cam_back]\n'
                          f"    model.preset: '{model}'\n    model.device: cpu\n"
                          '    model.threads: 1\n')
        node = subprocess.Popen(
            [sys.executable, '-m', 'insmapper_ros.node.main', '--ros-args', '--params-file',
             str(params)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        feeder = Feeder(domain)
        try:
            warm = None
            t0 = 1_700_000_000 * S
            for k in range(600):  # warm-up: until the node has produced outputs
                stamp = t0 + k * PERIOD_NS
                feeder.calibration(stamp)
                for cam in CAMS:
                    feeder.image(cam, stamp)
                time.sleep(PERIOD_NS / S)
                if len(feeder.outputs) >= 3:
                    warm = k + 1
                    break
            if warm is None:
                print('the node produced no output in the warm-up', file=sys.stderr)
                return 1
            print(f'warm after {warm} frames; node RSS {vm_kib(node.pid, "VmRSS") / 1024:.0f} MiB',
                  flush=True)
            bomb = jpeg_bomb(feeder.jpeg)

            def bombs(stamp_ns: int) -> None:
                for i in range(4):
                    stamp = stamp_ns + i * PERIOD_NS
                    feeder.image('cam_front', stamp)
                    feeder.image('cam_back', stamp, bomb)
                    time.sleep(PERIOD_NS / S)

            def future(stamp_ns: int) -> None:
                for i in range(4):
                    feeder.image('cam_back', stamp_ns + 100 * S + i * PERIOD_NS)
                    time.sleep(PERIOD_NS / S)

            k = run_case(feeder, node.pid, 'JPEG bombs (4 x 30000x30000 on cam_back)', warm + 1,
                         bombs, args.frames_after)
            run_case(feeder, node.pid, 'future stamps (4 x cam_back +100 s)', k + 1, future,
                     args.frames_after)
        finally:
            feeder.close()
            node.terminate()
            node.wait(30)
    return 0


if __name__ == '__main__':
    sys.exit(main())
