"""Node overhead and replay throughput on a bag (default: the sample bag, preset ``small``).

Runs InsMapperNode and the replay player in one process over DDS (localhost, a random domain).
The node's predictor is wrapped to time each ``predict`` call; the replay runs in lockstep, so
outputs pair one-to-one with calls. Per frame:

    overhead = processing_time_ms (receipt of the set's last image -> publish)
               - model time (wall time of MapPredictor.predict, preprocessing and decoding
                 included)

i.e. synchronisation, JPEG decoding, checks, message building and publishing. Target: mean
overhead <= 10 % of the model time for ``small``. The model time's preprocessing part
(``MapPredictor.last_timing.preprocess_ms``: letterbox resize + normalisation) is printed too:
with the node's reduced JPEG decoding (``input.reduced_decode``, on unless ``--full-decode``)
both it and the decoding shrink. Then a free-running replay (``--rate 0``,
no lockstep) measures the player's throughput in sets per second with the node dropping what it
cannot keep up with.

    python benchmarks/node_overhead.py [--bag bags/sample_nuscenes] [--preset small]
        [--device auto] [--sets 20] [--threads 1] [--rate 1] [--full-decode]

The player shares the process (and the GIL) with the node, so the numbers are pessimistic.
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


class TimedPredictor:
    """Wraps a predictor; records the wall time of every ``predict`` in ms."""

    def __init__(self, predictor) -> None:
        self.predictor = predictor
        self.times_ms: list[float] = []
        self.preprocess_ms: list[float] = []
        self.config = getattr(predictor, 'config', None)  # the node reads the model's input

    def predict(self, *args, **kwargs):
        start = time.perf_counter()
        out = self.predictor.predict(*args, **kwargs)
        self.times_ms.append((time.perf_counter() - start) * 1e3)
        timing = getattr(self.predictor, 'last_timing', None)
        if timing is not None:
            self.preprocess_ms.append(timing.preprocess_ms)
        return out


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, round(q / 100 * len(ordered)) - 1))]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--bag', type=Path, default=ROOT / 'bags' / 'sample_nuscenes')
    parser.add_argument('--preset', default='small', help='preset name or model config YAML')
    parser.add_argument('--checkpoint', default='', help="'' = bundled or fresh weights")
    parser.add_argument('--device', default='auto')
    parser.add_argument('--precision', default='fp32')
    parser.add_argument('--sets', type=int, default=20, help='lockstep sets to time')
    parser.add_argument('--threads', type=int, default=1, help='torch CPU threads')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='lockstep pacing on log time (1: cameras fire at their real '
                             'offsets, so decoding overlaps arrival; 0: each set in a burst)')
    parser.add_argument('--full-decode', action='store_true',
                        help='the node decodes JPEGs at full size (input.reduced_decode false)')
    args = parser.parse_args()
    if not args.bag.exists():
        print(f'bag {args.bag} not found (make it with: insmapper make-sample)', file=sys.stderr)
        return 1

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    import rclpy
    import torch
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from insmapper_ros.bags import bag_topics, read_frames, read_rig
    from insmapper_ros.node.model_loader import LoadedPredictor, load_predictor
    from insmapper_ros.node.node import InsMapperNode
    from insmapper_ros.node.replay import ReplayConfig, run_replay
    from insmapper_ros.rig import default_camera_order
    from insmapper_ros.topics import image_cameras

    torch.set_num_threads(args.threads)
    loaded = load_predictor(args.checkpoint, args.preset, args.device, args.precision)
    timed = TimedPredictor(loaded.predictor)
    present = set(image_cameras(list(bag_topics(args.bag))).values())
    cameras = list(default_camera_order(present))
    # Warm-up call (first call allocates) on the bag's first frame, outside the node.
    rig = read_rig(args.bag, cameras)
    first = next(iter(read_frames(args.bag, cameras)))
    loaded.predictor.predict([first.rgb(c) for c in cameras],
                             [cam.intrinsics for cam in rig.cameras],
                             [cam.base_from_optical for cam in rig.cameras], 0.3, 50)

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=random.randint(1, 99))
    node = InsMapperNode(
        predictor_factory=lambda p: LoadedPredictor(timed, loaded.description, loaded.device,
                                                    loaded.load_s),
        context=context, parameter_overrides=[
            Parameter('cameras', value=cameras), Parameter('use_sim_time', value=True),
            Parameter('input.reduced_decode', value=not args.full_decode)])
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    quiet = lambda line: None  # noqa: E731
    try:
        lock = run_replay(ReplayConfig(args.bag, rate=args.rate, lockstep=True, progress=False,
                                       max_sets=args.sets), context=context, log=quiet)
        model_ms = list(timed.times_ms)
        node._worker.wait_idle(60.0)
        # The node resets its synchroniser when the replay starts over (time jumps back).
        linger_s = 1.0 + 2.0 * max(model_ms) / 1e3
        free = run_replay(ReplayConfig(args.bag, rate=0.0, lockstep=False, progress=False,
                                       linger_s=linger_s), context=context, log=quiet)
    finally:
        executor.shutdown(timeout_sec=5.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)

    # In lockstep the k-th output is the k-th predict call (one set in flight at a time).
    processing = lock.processing_ms
    n = min(len(processing), len(model_ms))
    overhead = [processing[i] - model_ms[i] for i in range(n)]
    mean_model = statistics.fmean(model_ms[:n])
    print(f'bag {args.bag.name}, {len(cameras)} cameras, model {loaded.description} on '
          f'{loaded.device} ({args.precision}, {args.threads} CPU threads), JPEG decoding '
          f'{"full" if args.full_decode else "reduced"}')
    print(f'lockstep at rate {args.rate:g}: {lock.sets} sets, {lock.outputs} outputs, missing '
          f'{lock.missing_outputs}')
    print(f'model time (predict) ms: mean {mean_model:.1f}, p50 {pct(model_ms[:n], 50):.1f}, '
          f'p95 {pct(model_ms[:n], 95):.1f}')
    print(f'processing time (last image -> publish) ms: mean '
          f'{statistics.fmean(processing[:n]):.1f}, p50 {pct(processing[:n], 50):.1f}, '
          f'p95 {pct(processing[:n], 95):.1f}')
    print(f'node overhead ms: mean {statistics.fmean(overhead):.2f}, p50 {pct(overhead, 50):.2f}'
          f', p95 {pct(overhead, 95):.2f}, max {max(overhead):.2f}')
    if timed.preprocess_ms:
        pre = timed.preprocess_ms[:n]
        print(f'preprocessing (part of the model time) ms: mean {statistics.fmean(pre):.2f}, '
              f'p50 {pct(pre, 50):.2f}; overhead + preprocessing mean '
              f'{statistics.fmean(overhead) + statistics.fmean(pre):.2f}')
    print(f'overhead / model time: {100 * statistics.fmean(overhead) / mean_model:.1f} % '
          '(target <= 10 % for small)')
    print(f'lockstep throughput: {lock.sets / lock.wall_s:.2f} sets/s')
    print(f'free-running replay (rate 0): {free.sets} sets in {free.wall_s:.2f} s = '
          f'{free.sets / free.wall_s:.1f} sets/s ({free.messages / free.wall_s:.0f} msg/s); '
          f'node published {free.outputs}, dropped {free.node_dropped} (diagnostics)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
