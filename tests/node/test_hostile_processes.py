"""insmapper_node as a real process under hostile conditions (issue 14 items 7 and 8): a
double SIGINT while the model runs, and a checkpoint of NaN weights."""

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip('insmapper_msgs.msg', reason='insmapper_msgs not built: run setup.sh')
pytest.importorskip('tf2_msgs.msg', reason='tf2_msgs not built: run setup.sh')

from node_bags import CAMS, make_bag  # noqa: E402
from node_harness import TINY_MODEL, start_node  # noqa: E402
from node_harness import write_params as write_params_file  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.timeout(300)]


def write_params(path: Path, **values: str) -> Path:
    """Both cameras on one CPU thread with ``values`` (strings), the node's defaults otherwise."""
    return write_params_file(path, {'cameras': list(CAMS), 'model.device': 'cpu',
                                    'model.threads': 1, 'diagnostics.period_s': 0.3, **values})


class LogReader:
    """Collects a process's output on a thread so the test can wait for a line."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            self.lines.append(line)

    def text(self) -> str:
        return ''.join(self.lines)

    def wait_for(self, fragment: str, proc: subprocess.Popen, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if fragment in self.text():
                return
            if proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f'no {fragment!r} in the node log:\n{self.text()}')

    def join(self, timeout_s: float) -> None:
        self._thread.join(timeout_s)


class OutputWatcher:
    """Counts the node's ``~/map_elements`` messages from a subscriber in this process."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from msg_conversions.types import rclpy_types

        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('output_watcher', context=self.context)
        self.count = 0
        self.node.create_subscription(
            rclpy_types().msg('insmapper_msgs/msg/MapElementArray'),
            '/insmapper_node/map_elements', self._received, 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)

    def _received(self, msg) -> None:
        self.count += 1

    def __enter__(self) -> 'OutputWatcher':
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)
        self._thread.join(5.0)

    def wait(self, count: int, proc: subprocess.Popen, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and proc.poll() is None:
            if self.count >= count:
                return
            time.sleep(0.05)
        raise AssertionError(f'{self.count} outputs after {timeout_s} s, expected {count}')


def test_all_nan_checkpoint_stops_the_node_with_the_reason(tmp_path, ros_env):
    import torch

    from insmapper_ros.model.checkpoint import save_checkpoint
    from insmapper_ros.model.config import load_config
    from insmapper_ros.model.insmapper import build_model

    model = build_model(load_config(str(TINY_MODEL)))
    with torch.no_grad():
        for param in model.parameters():
            param.fill_(float('nan'))
    checkpoint = tmp_path / 'nan.safetensors'
    save_checkpoint(model, checkpoint)
    node = start_node(ros_env, write_params(tmp_path / 'params.yaml',
                                            **{'model.checkpoint': str(checkpoint)}))
    out, _ = node.communicate(timeout=120)
    assert node.returncode == 1, out
    assert 'Traceback' not in out
    fatal = [line for line in out.splitlines() if 'FATAL' in line]
    assert len(fatal) == 1, out
    assert 'nan.safetensors' in fatal[0] and 'non-finite' in fatal[0], out


@pytest.mark.slow
def test_double_sigint_during_inference_exits_cleanly(tmp_path, ros_env):
    from insmapper_ros.model.config import preset, save_config

    # The 'small' model on two cameras: hundreds of ms per set on a CPU, and a 10 Hz replay
    # keeps the worker busy, so the signals arrive while the model runs.
    config = preset('small')
    small2 = tmp_path / 'small2.yaml'
    save_config(config.replace(input=dataclasses.replace(config.input, num_cameras=2)), small2)
    bag = make_bag(tmp_path / 'scene', frames=600)
    node = start_node(ros_env, write_params(tmp_path / 'params.yaml',
                                            **{'model.preset': str(small2)}))
    log = LogReader(node)
    replay = None
    try:
        log.wait_for('waiting for', node, timeout_s=120)
        replay = subprocess.Popen(
            [sys.executable, '-m', 'insmapper_ros.node.replay', str(bag), '--rate', '1',
             '--no-progress'], env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        with OutputWatcher(int(ros_env['ROS_DOMAIN_ID'])) as outputs:
            outputs.wait(count=2, proc=node, timeout_s=120)  # the model is running sets
        node.send_signal(signal.SIGINT)
        time.sleep(0.1)  # the second Ctrl-C of a double press, ~100 ms later
        if node.poll() is None:
            node.send_signal(signal.SIGINT)
        node.wait(timeout=60)
    finally:
        if replay is not None:
            replay.kill()
            replay.wait()
        if node.poll() is None:
            node.kill()
            node.wait()
        log.join(5.0)
    out = log.text()
    assert node.returncode == 0, out
    assert 'Traceback' not in out and 'terminate called' not in out, out
