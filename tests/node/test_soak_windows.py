"""The soak benchmark (benchmarks/soak.py): its fault draws and window figures, and a short run.

The soak itself streams for an hour through a running node (docs/node.md, "Soak"). The fast tests
check the arithmetic its report rests on (benchmarks/soak_windows.py) on made-up events; the slow
one runs the script for 18 s through the tiny fresh-weights model on two cameras.
"""

import importlib.util
import json
import os
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from msg_conversions.errors import ConversionError
from msg_conversions.image import encode_rgb, encoded_image_size

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location('soak_windows',
                                               ROOT / 'benchmarks' / 'soak_windows.py')
soak = importlib.util.module_from_spec(_spec)
sys.modules['soak_windows'] = soak  # dataclasses look their module up there
_spec.loader.exec_module(soak)


def test_fault_draws_follow_the_seed_and_the_rate():
    def draws(seed, rate, n=20000):
        rng = random.Random(seed)
        return [soak.choose_fault(rng, rate) for _ in range(n)]

    assert draws(3, 0.1) == draws(3, 0.1)
    assert draws(3, 0.1) != draws(4, 0.1)
    assert set(draws(0, 0.0)) == {None}
    assert None not in draws(0, 1.0)
    faults = [f for f in draws(0, 0.1) if f is not None]
    assert 1600 < len(faults) < 2400  # 2000 expected; sd about 42
    assert set(faults) == set(soak.FAULT_KINDS)


def test_corrupt_jpeg_no_longer_has_a_readable_header():
    jpeg = encode_rgb(np.zeros((24, 32, 3), np.uint8))
    assert encoded_image_size(jpeg) == (32, 24)
    bad = soak.corrupt_jpeg(jpeg)
    assert len(bad) == len(jpeg) and bad[:2] == jpeg[:2]
    with pytest.raises(ConversionError):
        encoded_image_size(bad)


def test_node_counters_sum_faults_over_cameras():
    counters = soak.node_counters({
        'fault/decode/cam_front': '2', 'fault/decode/cam_back': '3', 'fault/tf_static': '1',
        'fault/stamp/cam_back': '0', 'sets_dropped': '4', 'outputs': '9', 'late/cam_back': '7'})
    assert counters == soak.NodeCounters(dropped=4, skipped=0,
                                         faults={'decode': 5, 'tf_static': 1, 'stamp': 0})
    assert soak.node_counters({}) == soak.NodeCounters()


def test_window_row_counts_what_happened_inside_the_window():
    sets = [soak.SentSet(1, 10.0, False), soak.SentSet(2, 20.0, False),
            soak.SentSet(3, 30.0, True), soak.SentSet(4, 299.5, False),
            soak.SentSet(5, 305.0, False)]
    outputs = [soak.Received(1, 10.4, 350.0), soak.Received(4, 300.3, 700.0),
               soak.Received(5, 305.2, 150.0)]
    injected = [(30.0, 'corrupt_jpeg'), (40.0, 'future_stamp'), (50.0, 'zero_stamp'),
                (400.0, 'jpeg_bomb')]
    before = soak.NodeCounters(dropped=1, skipped=2, faults={'decode': 4})
    after = soak.NodeCounters(dropped=1, skipped=3, faults={'decode': 5, 'stamp': 2})
    rss = [(0.0, 400 * 1024), (150.0, 460 * 1024), (295.0, 420 * 1024), (305.0, 999 * 1024)]
    row = soak.window_row(0, 0.0, 300.0, sets, outputs, injected, before, after, rss)
    assert (row['sets'], row['faulty_sets'], row['outputs']) == (4, 1, 1)
    assert row['lost'] == 1  # set 2; set 3 had a fault, set 4's output came after the window
    assert (row['dropped'], row['skipped']) == (0, 1)
    assert (row['injected/decode'], row['injected/stamp'], row['injected/size']) == (1, 2, 0)
    assert (row['node/decode'], row['node/stamp'], row['node/size']) == (1, 2, 0)
    assert row['e2e_p50_ms'] == pytest.approx(400.0) and row['node_p50_ms'] == 350.0
    assert (row['rss_end_mib'], row['rss_max_mib']) == (420.0, 460.0)
    late = soak.window_row(1, 300.0, 600.0, sets, outputs, injected, after, after, rss)
    assert late['e2e_p95_ms'] == pytest.approx(800.0) and late['injected/size'] == 1


def test_an_empty_window_has_no_latency():
    row = soak.window_row(0, 0.0, 60.0, [], [], [], soak.NodeCounters(), soak.NodeCounters(),
                          [])
    assert row['outputs'] == 0 and np.isnan(row['e2e_p50_ms']) and np.isnan(row['rss_end_mib'])


def test_longest_gap_counts_the_edges():
    assert soak.longest_gap_s([2.0, 3.0, 9.0], 0.0, 10.0) == 6.0
    assert soak.longest_gap_s([1.0, 2.0], 0.0, 30.0) == 28.0
    assert soak.longest_gap_s([], 5.0, 7.0) == 2.0


def rows_until(end_s):
    return [soak.window_row(0, 0.0, end_s, [], [], [], soak.NodeCounters(),
                            soak.NodeCounters(), [])]


def test_summary_fails_on_a_stall_a_death_or_no_output():
    steady = [soak.Received(k, float(k), 300.0) for k in range(1, 100)]
    lines, failed = soak.summary(rows_until(100.0), steady, '', stall_s=30.0)
    assert not failed and lines[-1].startswith('OK')
    stalled = [o for o in steady if not 40 <= o.received_s <= 80]
    lines, failed = soak.summary(rows_until(100.0), stalled, '', stall_s=30.0)
    assert failed and 'output stopped for 42.0 s' in lines[-1]
    lines, failed = soak.summary(rows_until(100.0), steady, 'the node exited with status -9',
                                 stall_s=30.0)
    assert failed and 'status -9' in lines[-1]
    assert soak.summary(rows_until(100.0), [], '', stall_s=30.0)[1]


def test_table_has_a_line_per_window_with_every_column():
    rows = rows_until(300.0) * 2
    lines = soak.table(rows).splitlines()
    assert len(lines) == 2 + len(rows)
    assert len({line.count('|') for line in lines}) == 1


@pytest.mark.slow
@pytest.mark.ros
@pytest.mark.timeout(400)
def test_a_short_soak_through_the_tiny_model_counts_every_fault(tmp_path):
    out = tmp_path / 'soak.json'
    run = subprocess.run(
        [sys.executable, str(ROOT / 'benchmarks' / 'soak.py'), '--duration-min', '0.3',
         '--window-min', '0.1', '--fault-rate', '0.2', '--seed', '0', '--cameras', 'cam_front',
         'cam_back', '--model-preset', str(ROOT / 'tests' / 'node' / 'tiny_model.yaml'),
         '--out', str(out), '--node-log', str(tmp_path / 'node.log')],
        env=dict(os.environ, OMP_NUM_THREADS='1'), capture_output=True, text=True, timeout=380)
    assert run.returncode == 0, run.stdout + run.stderr
    report = json.loads(out.read_text())
    rows = report['windows']
    assert len(rows) == 3 and report['summary'][-1].startswith('OK')
    total = {key: sum(r[key] for r in rows) for key in rows[0] if '/' in key or key in (
        'sets', 'faulty_sets', 'outputs')}
    assert total['sets'] >= 30 and total['faulty_sets'] > 0  # 36 sets at 2 Hz in 18 s
    assert total['outputs'] >= (total['sets'] - total['faulty_sets']) // 2
    for kind in ('camera_info', 'decode', 'size', 'stamp'):
        assert total[f'node/{kind}'] >= total[f'injected/{kind}'], (kind, total)
    assert sum(total[f'injected/{k}'] for k in ('camera_info', 'decode', 'size', 'stamp')) > 0
