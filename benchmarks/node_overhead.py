"""Node overhead, its stages and replay throughput on a bag, with the node's default model.

Runs InsMapperNode and the replay player in one process over DDS (localhost, a random domain),
with the node's default model (``--preset small_lite``: the bundled checkpoint, precision
``auto``) and parameters (``output.score_threshold`` 0.3 unless ``--score-threshold``). The
node's predictor is wrapped to time each ``predict`` call; the replay runs in lockstep, so
outputs pair one-to-one with calls. Per frame:

    overhead = processing_time_ms (receipt of the set's last image -> publish)
               - model time (wall time of MapPredictor.predict, preprocessing and decoding
                 included)

i.e. synchronisation, JPEG decoding, checks, message building and publishing. Target: mean
overhead <= 10 % of the model time. Wrappers around the node's steps split the processing time
into stages (mean and p50 per set, ms): ``handoff`` (last image's callback -> the worker starts
the set: synchroniser, the last image's decode started, queue, thread wake-up), ``checks``
(the worker's CameraInfo, transform, header size and calibration checks), ``decode`` (waiting
for the set's JPEGs on the decode pool, most decoded ahead as they arrived; ``decode cpu`` sums
the wall time of every decode, ahead or not), ``preprocess`` / ``network`` / ``postprocess``
(``MapPredictor.last_timing``), ``msg build`` (``elements_to_msg``) and ``rest`` (processing
time minus the stages); after the publish and outside the processing time: ``publish`` (the
typed map), ``markers`` (building and publishing ``~/markers``); ``gc`` is the time Python's
garbage collector ran (any thread, inside the other stages). Then a free-running replay
(``--rate 0``, no lockstep) measures the player's throughput in sets per second with the node
dropping what it cannot keep up with.

    python benchmarks/node_overhead.py [--bag bags/sample_nuscenes] [--preset small_lite]
        [--precision auto] [--device auto] [--sets 20] [--threads 1] [--rate 1]
        [--score-threshold S] [--full-decode]

The player shares the process (and the GIL) with the node, so the numbers are pessimistic.
"""

from __future__ import annotations

import argparse
import gc
import os
import random
import statistics
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Stages of the processing time, then those after the publish (printed in this order).
STAGES = ('handoff', 'checks', 'decode', 'decode cpu', 'preprocess', 'network', 'postprocess',
          'msg build', 'rest')
AFTER_PUBLISH = ('publish', 'markers')
# Time in Python's garbage collector (any thread), already inside the stages above.
INSIDE = ('gc',)


class TimedPredictor:
    """Wraps a predictor; records the wall time of every ``predict`` in ms and its stages."""

    def __init__(self, predictor, clock: StageClock) -> None:
        self.predictor = predictor
        self.clock = clock
        self.times_ms: list[float] = []
        self.preprocess_ms: list[float] = []
        self.config = getattr(predictor, 'config', None)  # the node reads the model's input

    def predict(self, *args, **kwargs):
        start = time.perf_counter()
        out = self.predictor.predict(*args, **kwargs)
        elapsed_ms = (time.perf_counter() - start) * 1e3
        self.times_ms.append(elapsed_ms)
        timing = getattr(self.predictor, 'last_timing', None)
        if timing is not None:
            self.preprocess_ms.append(timing.preprocess_ms)
            self.clock.add('preprocess', timing.preprocess_ms)
            self.clock.add('network', timing.model_ms)
            self.clock.add('postprocess', elapsed_ms - timing.preprocess_ms - timing.model_ms)
        return out


class StageClock:
    """Milliseconds per stage of each set, filled by wrappers around the node's steps.

    Lockstep keeps one set in flight, so the stages of a set are those recorded between two
    calls of :meth:`start`.
    """

    def __init__(self) -> None:
        self.sets: list[dict[str, float]] = []
        self._lock = threading.Lock()

    def start(self) -> None:
        with self._lock:
            self.sets.append(dict.fromkeys(STAGES + AFTER_PUBLISH + INSIDE, 0.0))

    def add(self, stage: str, ms: float) -> None:
        with self._lock:
            if self.sets:
                self.sets[-1][stage] += ms

    def timed(self, stage: str, func):
        """``func`` wrapped to add its wall time to ``stage``."""
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            try:
                return func(*args, **kwargs)
            finally:
                self.add(stage, (time.perf_counter() - start) * 1e3)
        return wrapper


def instrument(node, clock: StageClock) -> None:
    """Wrap the node's per-set steps so that ``clock`` records their stages."""
    from insmapper_ros.node import node as node_module
    from insmapper_ros.online import frame as frame_module

    assembler = node._assembler
    assemble, check = assembler.assemble, assembler._check
    worker = {}  # the thread that assembles sets: its checks are the 'checks' stage

    def timed_check(*args):
        if threading.get_ident() != worker.get('thread'):  # decoding ahead, in a callback
            return check(*args)
        return clock.timed('checks', check)(*args)

    def timed_assemble(synced):
        worker['thread'] = threading.get_ident()
        clock.start()
        start_ns = time.monotonic_ns()
        clock.add('handoff', (start_ns - synced.last_receipt_ns) / 1e6)
        before = clock.sets[-1]['checks']
        try:
            return assemble(synced)
        finally:
            wall_ms = (time.monotonic_ns() - start_ns) / 1e6
            clock.add('decode', wall_ms - (clock.sets[-1]['checks'] - before))

    assembler.assemble = timed_assemble
    assembler._check = timed_check
    collecting = {}

    def on_gc(phase, info):
        if phase == 'start':
            collecting['start'] = time.perf_counter()
        elif 'start' in collecting:
            clock.add('gc', (time.perf_counter() - collecting.pop('start')) * 1e3)

    gc.callbacks.append(on_gc)
    frame_module.image_msg_to_rgb = clock.timed('decode cpu', frame_module.image_msg_to_rgb)
    node_module.elements_to_msg = clock.timed('msg build', node_module.elements_to_msg)
    for name in ('elements_to_markers', 'map_msg_to_markers'):  # before / since issue 13
        if hasattr(node_module, name):
            setattr(node_module, name, clock.timed('markers', getattr(node_module, name)))
    node._pub_elements.publish = clock.timed('publish', node._pub_elements.publish)
    node._pub_markers.publish = clock.timed('markers', node._pub_markers.publish)


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, round(q / 100 * len(ordered)) - 1))]


def print_stages(sets: list[dict[str, float]], processing: list[float]) -> None:
    """Mean and p50 of every stage over the sets, ``rest`` = processing time minus stages."""
    for stages, total in zip(sets, processing, strict=True):
        stages['rest'] = total - sum(stages[s] for s in STAGES if s not in ('decode cpu', 'rest'))
    print('stage (ms)      mean     p50   share of processing (mean)')
    mean_total = statistics.fmean(processing)
    for stage in (*STAGES, *AFTER_PUBLISH, *INSIDE):
        values = [s[stage] for s in sets]
        share = ('' if stage in ('decode cpu', *AFTER_PUBLISH, *INSIDE)
                 else f'{100 * statistics.fmean(values) / mean_total:6.1f} %')
        note = (' (after publish)' if stage in AFTER_PUBLISH
                else ' (any thread, inside the stages)' if stage in INSIDE else '')
        print(f'{stage:<13} {statistics.fmean(values):7.2f} {pct(values, 50):7.2f}   '
              f'{share}{note}')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--bag', type=Path, default=ROOT / 'bags' / 'sample_nuscenes')
    parser.add_argument('--preset', default='small_lite', help='preset name or model config YAML')
    parser.add_argument('--checkpoint', default='', help="'' = bundled or fresh weights")
    parser.add_argument('--device', default='auto')
    parser.add_argument('--precision', default='auto')
    parser.add_argument('--sets', type=int, default=20, help='lockstep sets to time')
    parser.add_argument('--threads', type=int, default=1, help='torch CPU threads')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='lockstep pacing on log time (1: cameras fire at their real '
                             'offsets, so decoding overlaps arrival; 0: each set in a burst)')
    parser.add_argument('--score-threshold', type=float, default=None,
                        help="output.score_threshold (default: the node's, 0.3; the demo "
                             'uses 0)')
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
    clock = StageClock()
    timed = TimedPredictor(loaded.predictor, clock)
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
    overrides = [Parameter('cameras', value=cameras), Parameter('use_sim_time', value=True),
                 Parameter('input.reduced_decode', value=not args.full_decode)]
    if args.score_threshold is not None:
        overrides.append(Parameter('output.score_threshold', value=args.score_threshold))
    node = InsMapperNode(
        predictor_factory=lambda p: LoadedPredictor(timed, loaded.description, loaded.device,
                                                    loaded.load_s),
        context=context, parameter_overrides=overrides)
    instrument(node, clock)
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
        stage_sets = [dict(s) for s in clock.sets]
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
    n = min(len(processing), len(model_ms), len(stage_sets))
    overhead = [processing[i] - model_ms[i] for i in range(n)]
    mean_model = statistics.fmean(model_ms[:n])
    threshold = node._params.output_score_threshold
    print(f'bag {args.bag.name}, {len(cameras)} cameras, model {loaded.description} on '
          f'{loaded.device} ({args.threads} CPU threads), JPEG decoding '
          f'{"full" if args.full_decode else "reduced"}, score threshold {threshold:g}; '
          f'load average {os.getloadavg()[0]:.2f}')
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
          '(target <= 10 %)')
    print_stages(stage_sets[:n], processing[:n])
    print(f'lockstep throughput: {lock.sets / lock.wall_s:.2f} sets/s')
    print(f'free-running replay (rate 0): {free.sets} sets in {free.wall_s:.2f} s = '
          f'{free.sets / free.wall_s:.1f} sets/s ({free.messages / free.wall_s:.0f} msg/s); '
          f'node published {free.outputs}, dropped {free.node_dropped} (diagnostics)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
