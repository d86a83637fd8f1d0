"""The main job end to end (node process + lockstep replay + recording + report), shortened."""

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.ros


def test_demo_writes_report_bag_and_pngs(tmp_path):
    out = tmp_path / 'out'
    result = subprocess.run(
        [sys.executable, '-m', 'insmapper_ros.cli', 'demo', '--max-sets', '2', '--pngs', '2',
         '--out', str(out), '--device', 'cpu'],
        capture_output=True, text=True, timeout=400)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    report = json.loads((out / 'report.json').read_text())
    assert report['sets_published'] == 2
    assert report['outputs_received'] == 2 and report['missing_outputs'] == 0
    assert report['latency_ms_p50'] > 0
    assert report['accuracy'] is not None and 'mAP' in json.dumps(report['accuracy'])
    assert (out / 'predictions' / 'metadata.yaml').is_file()
    assert len(list((out / 'bev').glob('frame_*.png'))) == 2
    assert 'report:' in result.stdout and 'Accuracy' in (out / 'report.md').read_text()
    if report['fresh_weights']:
        assert 'FRESH' in result.stdout
