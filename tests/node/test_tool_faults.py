"""The tools fail fast, with one line, and leave nothing half-written (issue 14 items 5, 6).

``insmapper replay`` and ``insmapper demo`` as processes: a lockstep replay with no node, a
node that waits for a camera the bag lacks, bad CDR under ``--record``, and the demo with a
bad checkpoint, a truncated bag and a bag without ground truth, each next to an earlier
``--out`` that must survive.
"""

import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip('insmapper_msgs.msg', reason='insmapper_msgs not built: run setup.sh')
pytest.importorskip('tf2_msgs.msg', reason='tf2_msgs not built: run setup.sh')

from node_bags import CAMS, make_bag  # noqa: E402

from insmapper_ros.bags import BagWriter, bag_topics, iter_serialized  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.timeout(400)]

ROOT = Path(__file__).resolve().parents[2]
TINY_MODEL = Path(__file__).with_name('tiny_model.yaml')
SAMPLE_BAG = ROOT / 'bags' / 'sample_nuscenes'


def _insmapper(args, env, timeout_s=300):
    """Run ``insmapper ARGS``; the hang guard is generous, the tools must end long before."""
    return subprocess.run([sys.executable, '-m', 'insmapper_ros.cli', *args], env=env,
                          capture_output=True, text=True, timeout=timeout_s)


def _copy_bag(src: Path, dst: Path, keep=lambda topic: True, replace=None) -> Path:
    """``src`` rewritten to ``dst``: only ``keep`` topics, ``replace[(topic, k)]`` raw bytes."""
    topics = bag_topics(src)
    seen: dict[str, int] = {}
    with BagWriter(dst) as writer:
        for topic, info in topics.items():
            if keep(topic):
                qos = 'latched' if topic == '/tf_static' else 'sensor'
                writer.add_topic(topic, info.msgtype, qos)
        for topic, _, log_time, raw in iter_serialized(src):
            if not keep(topic):
                continue
            k = seen[topic] = seen.get(topic, -1) + 1
            writer.write_serialized(topic, log_time, (replace or {}).get((topic, k), raw))
    return dst


def _one_error_line(result, prefix: str) -> str:
    assert result.returncode == 1, result.stdout[-2000:] + result.stderr[-3000:]
    assert 'Traceback' not in result.stderr, result.stderr[-3000:]
    lines = [line for line in result.stderr.splitlines() if line.startswith(prefix)]
    assert len(lines) == 1, result.stderr[-3000:]
    return lines[0]


def _previous_out(tmp_path: Path) -> Path:
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'report.md').write_text('the previous run\n')
    return out


def _assert_previous_out_intact(out: Path) -> None:
    assert (out / 'report.md').read_text() == 'the previous run\n'
    assert sorted(p.name for p in out.iterdir()) == ['report.md']
    assert not list(out.parent.glob(f'.{out.name}.*'))  # no temporary folder left over


def test_lockstep_replay_without_a_node_fails_after_the_discovery_timeout(tmp_path, ros_env):
    bag = make_bag(tmp_path / 'scene', frames=2)
    result = _insmapper(['replay', str(bag), '--lockstep', '--rate', '0', '--no-progress',
                         '--discovery-timeout-s', '2', '--record', str(tmp_path / 'rec')],
                        ros_env, timeout_s=120)
    line = _one_error_line(result, 'insmapper replay:')
    assert 'no node publishes /insmapper_node/map_elements after 2 s' in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ['scene']  # no recording, no temp


def test_bad_cdr_ends_a_recording_replay_with_one_line_and_no_recording(tmp_path, ros_env):
    topic = f'/cameras/{CAMS[1]}/image_rect/compressed'
    bag = _copy_bag(make_bag(tmp_path / 'scene', frames=3), tmp_path / 'bad',
                    replace={(topic, 1): b'\x00\x01\x00\x00\x07\x00'})
    result = _insmapper(['replay', str(bag), '--rate', '0', '--no-progress',
                         '--discovery-timeout-s', '1', '--record', str(tmp_path / 'rec')],
                        ros_env, timeout_s=120)
    line = _one_error_line(result, 'insmapper replay:')
    assert topic in line and 'does not deserialise' in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ['bad', 'scene']


def test_lockstep_names_the_camera_the_node_waits_for_and_the_bag_lacks(tmp_path, ros_env):
    bag = _copy_bag(make_bag(tmp_path / 'scene', frames=2), tmp_path / 'front_only',
                    keep=lambda topic: CAMS[1] not in topic)
    params = tmp_path / 'params.yaml'
    params.write_text('/**:\n  ros__parameters:\n'
                      f"    cameras: [{', '.join(CAMS)}]\n"
                      f"    model.preset: '{TINY_MODEL}'\n    model.device: 'cpu'\n"
                      '    use_sim_time: true\n')
    node = subprocess.Popen([sys.executable, '-m', 'insmapper_ros.node.main', '--ros-args',
                             '--params-file', str(params)], env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        result = _insmapper(['replay', str(bag), '--lockstep', '--rate', '0', '--no-progress',
                             '--discovery-timeout-s', '120', '--timeout-s', '600'], ros_env)
        # The wait ends once the node subscribes; 60 s only bounds a slow discovery under load.
        paced = _insmapper(['replay', str(bag), '--rate', '0', '--no-progress',
                            '--discovery-timeout-s', '60'], ros_env)
    finally:
        node.send_signal(signal.SIGINT)
        node_log, _ = node.communicate(timeout=60)
    line = _one_error_line(result, 'insmapper replay:')
    assert f'/cameras/{CAMS[1]}/image_rect/compressed' in line and f"['{CAMS[1]}']" in line, \
        line + node_log[-2000:]
    assert paced.returncode == 0, paced.stdout + paced.stderr  # paced: a warning, not an error
    warnings = [w for w in paced.stdout.splitlines() if w.startswith('warning:')]
    assert any(f"['{CAMS[1]}']" in w and 'no output' in w for w in warnings), paced.stdout


def test_demo_with_a_bad_checkpoint_relays_the_node_reason_and_keeps_out(tmp_path, ros_env):
    if not (SAMPLE_BAG / 'metadata.yaml').is_file():
        pytest.skip(f'sample bag {SAMPLE_BAG} absent (insmapper make-sample)')
    out = _previous_out(tmp_path)
    missing = tmp_path / 'missing.safetensors'
    result = _insmapper(['demo', '--checkpoint', str(missing), '--out', str(out), '--device',
                         'cpu', '--max-sets', '1'], ros_env)
    line = _one_error_line(result, 'insmapper demo:')
    assert 'insmapper_node exited with status 1' in line and str(missing) in line, line
    _assert_previous_out_intact(out)
    assert str(missing) in (tmp_path / 'out.failed' / 'node.log').read_text()


def test_demo_refuses_a_truncated_bag_before_starting_and_keeps_out(tmp_path, ros_env):
    bag = make_bag(tmp_path / 'scene', frames=2)
    mcap = bag / 'scene.mcap'
    mcap.write_bytes(mcap.read_bytes()[:mcap.stat().st_size // 2])
    out = _previous_out(tmp_path)
    result = _insmapper(['demo', '--bag', str(bag), '--out', str(out)], ros_env, timeout_s=120)
    line = _one_error_line(result, 'insmapper demo:')
    assert str(bag) in line and 'not a readable rosbag2 bag' in line, line
    _assert_previous_out_intact(out)
    assert not (tmp_path / 'out.failed').exists()  # refused before anything ran


def test_demo_refuses_a_bag_without_ground_truth(tmp_path, ros_env):
    bag = make_bag(tmp_path / 'scene', frames=2)
    out = _previous_out(tmp_path)
    result = _insmapper(['demo', '--bag', str(bag), '--out', str(out)], ros_env, timeout_s=120)
    line = _one_error_line(result, 'insmapper demo:')
    assert 'no ground truth' in line and '/ground_truth/map_elements' in line, line
    _assert_previous_out_intact(out)
