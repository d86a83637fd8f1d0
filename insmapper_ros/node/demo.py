"""The main job (``insmapper demo``, ``launch_scripts/demo.sh``).

Starts ``insmapper_node`` with the bundled checkpoint (or fresh weights, said plainly), replays
the sample bag through it in lockstep over DDS while recording its outputs, then writes
``out/``: the predictions bag, ``report.md`` / ``report.json`` (frames, latency, drops, accuracy
per class against the bag's ground truth) and bird's-eye-view PNGs of predictions over ground
truth for a few frames. Everything runs on this machine: ROS traffic stays on localhost, on a
domain id of its own.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from insmapper_ros.devices import DEVICES

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_BAG = ROOT / 'bags' / 'sample_nuscenes'
NODE_NAME = 'insmapper_node'
PRED_TOPIC = f'/{NODE_NAME}/map_elements'
# Visualisation threshold of docs/spec/model.md section 2; the accuracy uses every prediction.
PNG_SCORE_THRESHOLD = 0.4


def build_parser() -> argparse.ArgumentParser:
    """Command-line options."""
    p = argparse.ArgumentParser(prog='insmapper demo', description=__doc__.splitlines()[0])
    p.add_argument('--bag', type=Path, default=DEFAULT_BAG,
                   help='bag to replay (default: %(default)s)')
    p.add_argument('--checkpoint', default='',
                   help="model checkpoint; '' = the bundled one (fresh weights if none)")
    p.add_argument('--preset', default='small', help='preset for fresh weights (default: small)')
    p.add_argument('--device', default='auto', choices=DEVICES)
    p.add_argument('--threads', type=int, default=1,
                   help='CPU threads for the model (default 1: fastest on a small shared CPU)')
    p.add_argument('--out', type=Path, default=ROOT / 'out', help='output folder (replaced)')
    p.add_argument('--pngs', type=int, default=4, help='bird\'s-eye-view PNGs to draw')
    p.add_argument('--max-sets', type=int, default=None, help='replay only this many sets')
    p.add_argument('--timeout-s', type=float, default=120.0,
                   help='longest wait for one output of the node')
    return p


def start_node(args: argparse.Namespace, env: dict[str, str], log_path: Path) -> subprocess.Popen:
    """The node as its own process, with sim time and every prediction kept (threshold 0)."""
    params = {'use_sim_time': 'true', 'model.checkpoint': args.checkpoint or "''",
              'model.preset': args.preset, 'model.device': args.device,
              'model.threads': str(args.threads),
              'output.score_threshold': '0.0', 'output.max_elements': '50'}
    cmd = [sys.executable, '-m', 'insmapper_ros.node.main', '--ros-args']
    for key, value in params.items():
        cmd += ['-p', f'{key}:={value}']
    log = log_path.open('w')
    return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)


def stop_node(node: subprocess.Popen) -> int:
    """SIGINT, then wait; escalate only if the node ignores it."""
    if node.poll() is None:
        node.send_signal(signal.SIGINT)
        try:
            node.wait(timeout=20)
        except subprocess.TimeoutExpired:
            node.kill()
            node.wait()
    return node.returncode


def model_line(log_path: Path) -> str:
    """The node's own line about what it loaded (checkpoint path or FRESH WEIGHTS)."""
    for line in log_path.read_text(errors='replace').splitlines():
        if 'FRESH WEIGHTS' in line or 'checkpoint' in line.lower():
            text = line.split(']: ', 1)[-1].strip()
            return text.removeprefix('model: ')
    return 'unknown (see node.log)'


def draw_pngs(bag: Path, predictions_bag: Path, out: Path, count: int) -> list[Path]:
    """BEV PNGs of ``count`` frames spread over the replay."""
    import cv2

    from insmapper_ros.bags import read_ground_truth, read_map_elements
    from insmapper_ros.evaluation.cli import match_by_stamp
    from insmapper_ros.visualize import draw_bev

    gt = read_ground_truth(bag)
    pred = read_map_elements(predictions_bag, PRED_TOPIC)
    pairs, _ = match_by_stamp(gt, pred, window_ns=100_000_000)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for index in np.unique(np.linspace(0, len(pairs) - 1, num=min(count, len(pairs))).astype(int)):
        gt_elements, predicted = pairs[index]
        shown = [e for e in predicted if e.score >= PNG_SCORE_THRESHOLD]
        title = f'frame {index}: {len(shown)} predictions >= {PNG_SCORE_THRESHOLD}'
        path = out / f'frame_{index:03d}.png'
        cv2.imwrite(str(path), draw_bev(shown, gt_elements, title=title))
        paths.append(path)
    return paths


def evaluate(bag: Path, predictions_bag: Path, json_path: Path) -> tuple[dict | None, str]:
    """``insmapper eval`` on the recorded predictions: (its JSON, its terminal table)."""
    from insmapper_ros.evaluation import cli as eval_cli

    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = eval_cli.main(['--predictions', str(predictions_bag), '--pred-topic',
                                PRED_TOPIC, '--gt', str(bag), '--json', str(json_path)])
    table = printed.getvalue()
    print(table, end='')
    ok = status == 0 and json_path.exists()
    return (json.loads(json_path.read_text()) if ok else None), table


def write_report(out: Path, facts: dict, table: str) -> Path:
    """``report.json`` and a short ``report.md`` (facts, then the accuracy table)."""
    (out / 'report.json').write_text(json.dumps(facts, indent=2) + '\n')
    lines = ['# insmapper demo report', '']
    lines += [f'- {key}: {value}' for key, value in facts.items() if key != 'accuracy']
    lines += ['', '## Accuracy (Chamfer AP at 0.5 / 1.0 / 1.5 m, MapTR protocol; TOPO)', '',
              '```', table.rstrip(), '```']
    path = out / 'report.md'
    path.write_text('\n'.join(lines) + '\n')
    return path


def main(argv: list[str] | None = None) -> int:
    """Run the main job; returns 0 when every set produced an output."""
    import rclpy

    from insmapper_ros.node.replay import ReplayConfig, run_replay

    args = build_parser().parse_args(argv)
    if not (args.bag / 'metadata.yaml').is_file():
        print(f'insmapper demo: no bag at {args.bag} (metadata.yaml missing)', file=sys.stderr)
        return 1
    out = args.out
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(100, 200)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
    print(f'[demo] starting {NODE_NAME} (log: {out / "node.log"})', flush=True)
    node = start_node(args, env, out / 'node.log')
    predictions_bag = out / 'predictions'
    start = time.monotonic()
    try:
        rclpy.init(args=['insmapper_demo'])
        try:
            summary = run_replay(ReplayConfig(
                bag=args.bag, rate=0.0, lockstep=True, record=predictions_bag,
                node_name=NODE_NAME, output_timeout_s=args.timeout_s,
                discovery_timeout_s=180.0, max_sets=args.max_sets))
        finally:
            rclpy.try_shutdown()
    finally:
        node_status = stop_node(node)
    wall_s = time.monotonic() - start
    for line in summary.lines():
        print(f'[demo] {line}')
    loaded = model_line(out / 'node.log')
    fresh = 'FRESH WEIGHTS' in loaded
    if fresh:
        print('[demo] NOTE: the node ran with FRESH (random) WEIGHTS: no trained checkpoint is '
              'bundled yet, so the map below is not meaningful.')
    accuracy, table = evaluate(args.bag, predictions_bag, out / 'accuracy.json')
    pngs = draw_pngs(args.bag, predictions_bag, out / 'bev', args.pngs)
    ms = np.array(summary.processing_ms) if summary.processing_ms else np.array([np.nan])
    facts = {
        'bag': str(args.bag), 'model': loaded, 'fresh_weights': fresh,
        'sets_published': summary.sets, 'outputs_received': summary.outputs,
        'missing_outputs': summary.missing_outputs, 'skipped_by_node': summary.skipped_sets,
        'node_dropped_sets': summary.node_dropped,
        'latency_ms_p50': round(float(np.percentile(ms, 50)), 1),
        'latency_ms_p95': round(float(np.percentile(ms, 95)), 1),
        'wall_s': round(wall_s, 1), 'node_exit_status': node_status,
        'predictions_bag': str(predictions_bag), 'bev_pngs': [str(p) for p in pngs],
        'accuracy': accuracy,
    }
    report = write_report(out, facts, table)
    print(f'[demo] report: {report}')
    print(f'[demo] predictions bag: {predictions_bag}')
    print(f'[demo] bird\'s-eye views: {", ".join(str(p) for p in pngs)}')
    return 0 if summary.missing_outputs == 0 and summary.outputs > 0 else 1


if __name__ == '__main__':
    sys.exit(main())
