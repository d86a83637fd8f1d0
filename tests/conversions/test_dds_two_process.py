"""Two real processes over DDS: one publishes MapElementArray + CompressedImage, one decodes."""

import json
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

PEER = Path(__file__).with_name('dds_peer.py')


def test_map_and_image_cross_processes():
    pytest.importorskip('insmapper_msgs.msg', reason='insmapper_msgs not built: run setup.sh')
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(100, 200)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    receiver = subprocess.Popen([sys.executable, str(PEER), 'receive'], env=env,
                                stdout=subprocess.PIPE, text=True)
    publisher = subprocess.Popen([sys.executable, str(PEER), 'publish'], env=env,
                                 stdout=subprocess.DEVNULL)
    try:
        out, _ = receiver.communicate(timeout=60)
    finally:
        publisher.kill()
        publisher.wait()
    got = json.loads(out.strip().splitlines()[-1])
    assert got['image'] == {'stamp_ns': 1_600_000_000_250_000_000, 'equal': True}
    assert got['map']['stamp_ns'] == 1_600_000_000_250_000_000
    assert got['map']['frame'] == 'base_link'
    assert got['map']['category'] == 2
    assert got['map']['score'] == pytest.approx(0.75)
    assert got['map']['points'] == [[0.0, 1.0], [2.5, -3.0], [10.0, 4.0]]
