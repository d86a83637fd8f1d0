"""The main job (``insmapper demo``, ``launch_scripts/demo.sh``).

Starts ``insmapper_node`` with the bundled checkpoint (or fresh weights, said plainly), replays
the sample bag through it in lockstep over DDS while recording its outputs, then writes
``out/``: the predictions bag, ``report.md`` / ``report.json`` (frames, latency, drops, accuracy
per class against the bag's ground truth) and bird's-eye-view PNGs of predictions over ground
truth for a few frames. Everything runs on this machine: ROS traffic stays on localhost, on a
domain id of its own.

Failures (issue 14 items 5, 6): the bag is checked before the node starts (readable, with
ground truth); the run writes into a hidden ``.<out>.partial-<pid>`` folder next to ``out/``
which replaces ``out/`` only when the run succeeded, so a failed run never destroys the
previous results; a failed run's folder is kept as ``<out>.failed`` (its ``node.log`` says
more). A node that exits early (a bad checkpoint) ends the replay at once and its reason is
relayed. Every failure prints one ``insmapper demo: ...`` line and exits 1.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import random
import re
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
    p.add_argument('--preset', default='small_lite',
                   help='preset for fresh weights (default: small_lite)')
    p.add_argument('--device', default='auto', choices=DEVICES)
    p.add_argument('--threads', type=int, default=1,
                   help='CPU threads for the model (default 1: fastest on a small shared CPU)')
    p.add_argument('--out', type=Path, default=ROOT / 'out',
                   help='output folder (replaced once the run succeeded)')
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
    """``insmapper eval`` on the recorded predictions: (its JSON or None, its table or error)."""
    from insmapper_ros.evaluation import cli as eval_cli

    printed, errors = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(printed), contextlib.redirect_stderr(errors):
        status = eval_cli.main(['--predictions', str(predictions_bag), '--pred-topic',
                                PRED_TOPIC, '--gt', str(bag), '--json', str(json_path)])
    if status != 0 or not json_path.exists():
        return None, errors.getvalue().strip() or f'insmapper eval exited {status}'
    table = printed.getvalue()
    print(table, end='')
    return json.loads(json_path.read_text()), table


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


class DemoError(Exception):
    """A demo run failed; the message is the one line printed."""


def check_bag(bag: Path) -> None:
    """Refuse, before the node starts, a bag the demo cannot replay and score.

    Args:
        bag: the ``--bag`` directory.

    Raises:
        DemoError: no bag, an unreadable one (e.g. truncated, or left by a killed writer), or
            one without ground truth.
    """
    from insmapper_ros.bags import bag_topics
    from insmapper_ros.errors import DataError
    from insmapper_ros.topics import GT_ELEMENTS_TOPIC

    try:
        topics = bag_topics(bag)
    except DataError as err:
        raise DemoError(str(err)) from err
    if topics.get(GT_ELEMENTS_TOPIC) is None or topics[GT_ELEMENTS_TOPIC].count == 0:
        raise DemoError(f'bag {str(bag)!r} has no ground truth ({GT_ELEMENTS_TOPIC}), which '
                        'the report scores against; insmapper replay plays such a bag')


def node_reason(log_path: Path) -> str:
    """The node's own last FATAL or ERROR line, or a pointer to its log."""
    lines = [line.split(']: ', 1)[-1].strip() for line in
             log_path.read_text(errors='replace').splitlines()
             if '[FATAL]' in line or '[ERROR]' in line]
    return lines[-1] if lines else f'see {log_path}'


def replace_dir(src: Path, dst: Path) -> None:
    """Move the folder ``src`` to ``dst``, replacing what was there only at the very end."""
    old = dst.with_name(f'.{dst.name}.old-{os.getpid()}')
    if dst.exists():
        dst.rename(old)
    src.rename(dst)
    shutil.rmtree(old, ignore_errors=True)


def run(args: argparse.Namespace, work: Path, out: Path) -> dict:
    """Node + lockstep replay + evaluation + report, written into ``work``; the facts.

    Paths in the report name ``out``, where ``work`` goes when the run succeeds.

    Args:
        args: the command line.
        work: the run's own (temporary) folder, created and empty.
        out: the final ``--out`` folder.

    Returns:
        The report's facts.

    Raises:
        DemoError: the node exited or went away, the bag failed mid-replay, outputs were
            missing, or the evaluation failed (the report is written first when it can be).
    """
    import rclpy

    from insmapper_ros.errors import InsMapperError
    from insmapper_ros.node.replay import ReplayConfig, run_replay

    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(100, 200)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
    log_path = work / 'node.log'
    print(f'[demo] starting {NODE_NAME} (log: {log_path})', flush=True)
    node = start_node(args, env, log_path)

    def node_gone() -> str | None:
        if node.poll() is None:
            return None
        return f'{NODE_NAME} exited with status {node.returncode}: {node_reason(log_path)}'

    start = time.monotonic()
    try:
        rclpy.init(args=['insmapper_demo'])
        try:
            summary = run_replay(ReplayConfig(
                bag=args.bag, rate=0.0, lockstep=True, record=work / 'predictions',
                node_name=NODE_NAME, output_timeout_s=args.timeout_s,
                discovery_timeout_s=180.0, max_sets=args.max_sets), node_gone=node_gone)
        except InsMapperError as err:
            raise DemoError(node_gone() or str(err)) from err
        finally:
            rclpy.try_shutdown()
    finally:
        node_status = stop_node(node)
    wall_s = time.monotonic() - start
    for line in summary.lines():
        print(f'[demo] {line}')
    if summary.outputs == 0:
        raise DemoError(f'no output for any of the {summary.sets} sets (node log: {log_path})')
    loaded = model_line(log_path)
    fresh = 'FRESH WEIGHTS' in loaded
    if fresh:
        print('[demo] NOTE: the node ran with FRESH (random) WEIGHTS: no trained checkpoint is '
              'bundled yet, so the map below is not meaningful.')
    accuracy, table = evaluate(args.bag, work / 'predictions', work / 'accuracy.json')
    pngs = (draw_pngs(args.bag, work / 'predictions', work / 'bev', args.pngs)
            if accuracy is not None else [])
    ms = np.array(summary.processing_ms) if summary.processing_ms else np.array([np.nan])
    facts = {
        'bag': str(args.bag), 'model': loaded, 'fresh_weights': fresh,
        # the node appends '[precision <p>]' (auto resolved); the backend is torch's fast path
        'precision': (re.findall(r'\[precision (\w+)\]', loaded) or ['unknown'])[0],
        'backend': 'torch',
        'sets_published': summary.sets, 'outputs_received': summary.outputs,
        'missing_outputs': summary.missing_outputs, 'skipped_by_node': summary.skipped_sets,
        'node_dropped_sets': summary.node_dropped,
        'latency_ms_p50': round(float(np.percentile(ms, 50)), 1),
        'latency_ms_p95': round(float(np.percentile(ms, 95)), 1),
        'wall_s': round(wall_s, 1), 'node_exit_status': node_status,
        'predictions_bag': str(out / 'predictions'),
        'bev_pngs': [str(out / p.relative_to(work)) for p in pngs],
        'accuracy': accuracy,
    }
    write_report(work, facts, table if accuracy is not None else f'(not scored: {table})')
    if summary.missing_outputs:
        raise DemoError(f'{summary.missing_outputs} of {summary.sets} sets got no output '
                        f'within {args.timeout_s:g} s')
    if accuracy is None:
        raise DemoError(f'the evaluation failed: {table}')
    return facts


def main(argv: list[str] | None = None) -> int:
    """Run the main job; returns 0 when every set produced an output and was scored, else 1."""
    args = build_parser().parse_args(argv)
    out = args.out.absolute()
    work = out.with_name(f'.{out.name}.partial-{os.getpid()}')
    failed = out.with_name(f'{out.name}.failed')
    try:
        if out.exists() and not out.is_dir():
            raise DemoError(f'--out {str(out)!r} is a file, not a folder')
        check_bag(args.bag)
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir(parents=True)
        facts = run(args, work, out)
    except DemoError as err:
        kept = ''
        if work.exists():
            shutil.rmtree(failed, ignore_errors=True)
            work.rename(failed)
            kept = f'; this run is in {failed}'
        untouched = f'; {out} is as it was' if out.exists() else ''
        print(f'insmapper demo: {err}{untouched}{kept}', file=sys.stderr)
        return 1
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    replace_dir(work, out)
    print(f'[demo] report: {out / "report.md"}')
    print(f'[demo] predictions bag: {facts["predictions_bag"]}')
    print(f'[demo] bird\'s-eye views: {", ".join(facts["bev_pngs"])}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
