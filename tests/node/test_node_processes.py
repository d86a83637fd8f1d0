"""Real processes over DDS: insmapper_node + lockstep replay of a bag + recorder.

The node runs a tiny fresh-weights model (tests/node/tiny_model.yaml) on the CPU.
"""

import dataclasses
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('insmapper_msgs.msg', reason='insmapper_msgs not built: run setup.sh')
pytest.importorskip('tf2_msgs.msg', reason='tf2_msgs not built: run setup.sh')

from node_bags import CAMS, frame_stamps, make_bag  # noqa: E402
from node_harness import TINY_MODEL, start_node, stop  # noqa: E402
from node_harness import write_params as write_params_file  # noqa: E402

from insmapper_ros.bags import iter_messages  # noqa: E402
from insmapper_ros.node.diagnostics import values_of  # noqa: E402
from msg_conversions.map_elements import msg_to_elements  # noqa: E402
from msg_conversions.time import stamp_to_ns  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.timeout(240)]

FRAMES = 5


def write_params(path: Path, **overrides) -> Path:
    """The tiny fresh-weights model on sim time, every score kept, with ``overrides``."""
    return write_params_file(path, {
        'cameras': list(CAMS), 'model.preset': str(TINY_MODEL), 'model.device': 'cpu',
        'output.score_threshold': 0.0, 'output.max_elements': 5, 'diagnostics.period_s': 0.3,
        'use_sim_time': True, **overrides})


def test_lockstep_replay_yields_one_output_per_set_in_order(tmp_path, ros_env):
    bag = make_bag(tmp_path / 'scene', frames=FRAMES)
    node = start_node(ros_env, write_params(tmp_path / 'params.yaml'))
    out_bag = tmp_path / 'outputs'
    try:
        replay = subprocess.run(
            [sys.executable, '-m', 'insmapper_ros.node.replay', str(bag), '--lockstep',
             '--rate', '0', '--record', str(out_bag), '--no-progress', '--timeout-s', '60'],
            env=ros_env, capture_output=True, text=True, timeout=180)
    finally:
        code, node_log = stop(node, signal.SIGTERM)
    assert replay.returncode == 0, replay.stdout + replay.stderr + node_log
    assert f'{FRAMES} synchronised sets' in replay.stdout
    assert 'missing 0' in replay.stdout
    assert code == 0 and 'Traceback' not in node_log, node_log  # clean SIGTERM shutdown
    assert 'FRESH WEIGHTS' in node_log
    assert 'time jumped back' not in node_log  # /clock only moves forward during a replay

    elements = [m.msg for m in iter_messages(out_bag, ['/insmapper_node/map_elements'])]
    markers = [m.msg for m in iter_messages(out_bag, ['/insmapper_node/markers'])]
    diagnostics = [m.msg for m in iter_messages(out_bag, ['/diagnostics'])]
    assert [stamp_to_ns(m.header.stamp) for m in elements] == frame_stamps(FRAMES)
    assert len(markers) == len(elements)
    for typed, drawn in zip(elements, markers, strict=True):
        assert typed.header.frame_id == 'base_link'
        assert typed.processing_time_ms > 0.0
        assert len(typed.elements) == 5
        assert drawn.markers[0].action == 3  # DELETEALL
        strips = drawn.markers[1:]
        assert len(strips) == len(typed.elements)
        for element, strip in zip(msg_to_elements(typed), strips, strict=True):
            assert stamp_to_ns(strip.header.stamp) == stamp_to_ns(typed.header.stamp)
            assert strip.ns == element.class_name
            got = np.array([[p.x, p.y] for p in strip.points])
            np.testing.assert_allclose(got, element.points_m, atol=1e-4)
    names = {s.name for d in diagnostics for s in d.status}
    assert {'insmapper_node: synchronisation', 'insmapper_node: inputs',
            'insmapper_node: inference'} <= names
    inference = [s for d in diagnostics for s in d.status if s.name.endswith('inference')]
    values = values_of(inference[-1])
    assert values['model_device'] == 'cpu'
    assert 'FRESH WEIGHTS' in values['model']


SHIPPED_PARAMS = Path(__file__).resolve().parents[2] / 'insmapper_ros' / 'config' / \
    'insmapper_node.yaml'


def test_model_that_fails_to_load_stops_with_one_message(ros_env):
    # The shipped parameters file, as rcl parses it, plus one override on the command line.
    node = subprocess.Popen(
        [sys.executable, '-m', 'insmapper_ros.node.main', '--ros-args', '--params-file',
         str(SHIPPED_PARAMS), '-p', 'model.checkpoint:=/nonexistent.pt'],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out, _ = node.communicate(timeout=60)
    assert node.returncode == 1, out
    assert 'Traceback' not in out
    fatal = [line for line in out.splitlines() if 'FATAL' in line]
    assert len(fatal) == 1 and '/nonexistent.pt' in fatal[0], out


def test_invalid_parameter_stops_with_reason(tmp_path, ros_env):
    params = write_params(tmp_path / 'params.yaml', **{'image_transport': 'theora'})
    node = start_node(ros_env, params)
    out, _ = node.communicate(timeout=60)
    assert node.returncode == 1, out
    assert 'image_transport' in out and 'Traceback' not in out


SAMPLE_BAG = Path(__file__).resolve().parents[2] / 'bags' / 'sample_nuscenes'
SAMPLE_SETS = 12


def test_sample_bag_lockstep_every_set_one_output(tmp_path, ros_env):
    if not (SAMPLE_BAG / 'metadata.yaml').is_file():
        pytest.skip(f'sample bag {SAMPLE_BAG} absent (insmapper make-sample)')
    from insmapper_ros.bags import read_ground_truth
    from insmapper_ros.model.config import load_config, save_config
    from insmapper_ros.rig import NUSCENES_CAMERAS

    config = load_config(TINY_MODEL)
    six = tmp_path / 'tiny6.yaml'
    save_config(config.replace(input=dataclasses.replace(config.input, num_cameras=6)), six)
    params = write_params(tmp_path / 'params.yaml', cameras=list(NUSCENES_CAMERAS),
                          **{'model.preset': str(six)})
    node = start_node(ros_env, params)
    out_bag = tmp_path / 'outputs'
    try:
        replay = subprocess.run(
            [sys.executable, '-m', 'insmapper_ros.node.replay', str(SAMPLE_BAG), '--lockstep',
             '--rate', '0', '--record', str(out_bag), '--no-progress', '--timeout-s', '60',
             '--max-sets', str(SAMPLE_SETS)],
            env=ros_env, capture_output=True, text=True, timeout=200)
    finally:
        code, node_log = stop(node, signal.SIGINT)
    assert replay.returncode == 0, replay.stdout + replay.stderr + node_log
    assert code == 0, node_log
    stamps = [stamp_to_ns(m.msg.header.stamp)
              for m in iter_messages(out_bag, ['/insmapper_node/map_elements'])]
    gt = sorted(read_ground_truth(SAMPLE_BAG))
    assert len(gt) == 40
    # Set stamp = cam_front's, which fires 15 ms after the sample (LIDAR_TOP) time.
    assert stamps == [g + 15_000_000 for g in gt[:SAMPLE_SETS]]


def test_paced_replay_publishes_clock_and_keeps_log_time_pace(tmp_path, ros_env):
    from node_bags import PERIOD_NS, T0
    frames = 10
    bag = make_bag(tmp_path / 'scene', frames=frames)
    node = start_node(ros_env, write_params(tmp_path / 'params.yaml'))
    out_bag = tmp_path / 'outputs'
    try:
        # Wait until the node is up so the paced run is not spent in discovery.
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and 'waiting for' not in node.stdout.readline():
            pass
        start = time.monotonic()
        replay = subprocess.run(
            [sys.executable, '-m', 'insmapper_ros.node.replay', str(bag), '--rate', '2',
             '--record', str(out_bag), '--no-progress'],
            env=ros_env, capture_output=True, text=True, timeout=120)
        wall_s = time.monotonic() - start
    finally:
        code, node_log = stop(node, signal.SIGINT)
    assert replay.returncode == 0, replay.stdout + replay.stderr
    assert code == 0 and 'Traceback' not in node_log, node_log  # clean SIGINT shutdown
    bag_span_s = (frames - 1) * PERIOD_NS / 1e9
    assert wall_s >= bag_span_s / 2  # paced at twice log-time speed
    outputs = list(iter_messages(out_bag, ['/insmapper_node/map_elements']))
    stamps = [stamp_to_ns(m.msg.header.stamp) for m in outputs]
    assert stamps, replay.stdout + node_log
    assert stamps == sorted(stamps) and set(stamps) <= set(frame_stamps(frames))
    # The recorder follows /clock: log times lie on the bag's timeline, not the wall clock.
    for m in outputs:
        assert T0 <= m.log_time_ns <= T0 + frames * PERIOD_NS


def test_lockstep_moves_on_when_the_node_skips_a_corrupt_set(tmp_path, ros_env):
    bag = make_bag(tmp_path / 'scene', frames=4, corrupt=(1, 'cam_back'))
    node = start_node(ros_env, write_params(tmp_path / 'params.yaml'))
    try:
        start = time.monotonic()
        replay = subprocess.run(
            [sys.executable, '-m', 'insmapper_ros.node.replay', str(bag), '--lockstep',
             '--rate', '0', '--no-progress', '--timeout-s', '60'],
            env=ros_env, capture_output=True, text=True, timeout=120)
        took_s = time.monotonic() - start
    finally:
        code, node_log = stop(node, signal.SIGINT)
    assert replay.returncode == 0, replay.stdout + replay.stderr + node_log
    assert 'outputs received 3' in replay.stdout and 'skipped by the node 1' in replay.stdout
    assert took_s < 40, 'the skip must be noticed from /diagnostics, not by the timeout'
    assert code == 0
    assert 'cam_back: decode' in node_log


def test_record_command_stops_on_sigint_and_leaves_a_bag(tmp_path, ros_env):
    from insmapper_ros.bags import bag_topics
    out = tmp_path / 'rec'
    proc = subprocess.Popen([sys.executable, '-m', 'insmapper_ros.node.record', str(out)],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and 'recording' not in proc.stdout.readline():
        pass
    code, log = stop(proc, signal.SIGINT)
    assert code == 0 and 'Traceback' not in log, log
    assert set(bag_topics(out)) == {'/insmapper_node/map_elements', '/insmapper_node/markers',
                                    '/diagnostics'}
