"""Crash tolerance of written bags: chunks on disk as they go, real CRCs, ``bag-recover``."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from insmapper_ros.bags import BagWriter, iter_messages
from insmapper_ros.bags.recover import main as recover_main
from insmapper_ros.bags.recover import recover_bag
from insmapper_ros.errors import DataError
from msg_conversions.types import rosbags_types

T0 = 1_700_000_000_000_000_000
ROOT = Path(__file__).resolve().parents[2]

# Writes numbered messages in place, flushing every 0.1 s, printing each index once written.
_CHILD = """
import sys, time
from insmapper_ros.bags import BagWriter
from msg_conversions.types import rosbags_types
types = rosbags_types()
writer = BagWriter(sys.argv[1], atomic=False, flush_period_s=0.1)
writer.add_topic('/a', 'std_msgs/msg/String', 'reliable')
i = 0
while True:
    msg = types.make('std_msgs/msg/String', data=str(i))
    writer.write('/a', 1_700_000_000_000_000_000 + i, msg)
    print(i, flush=True)
    i += 1
    time.sleep(0.004)
"""


def _mcap_count(bag: Path) -> int:
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        return sum(1 for _ in make_reader(f).iter_messages())


def test_killed_writer_loses_only_the_unflushed_tail(tmp_path):
    bag = tmp_path / 'bag'
    env = {**os.environ, 'PYTHONPATH': str(ROOT)}
    child = subprocess.Popen([sys.executable, '-c', _CHILD, str(bag)], stdout=subprocess.PIPE,
                             text=True, env=env)
    seen = -1
    start = time.monotonic()
    try:
        for line in child.stdout:
            seen = int(line)
            if time.monotonic() - start > 2.5 and seen >= 100:
                break
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    published = seen + 1
    assert (bag / 'bag.mcap').stat().st_size > 0
    with pytest.raises(DataError, match='bag-recover'):
        list(iter_messages(bag))
    assert recover_main([str(bag)]) == 0
    rosbags_seen = [int(m.msg.data) for m in iter_messages(bag)]
    # Everything up to the last flush (at most 0.1 s before the kill) survives, in order.
    assert rosbags_seen == list(range(len(rosbags_seen)))
    assert len(rosbags_seen) >= 0.8 * published, (len(rosbags_seen), published)
    assert _mcap_count(bag) == len(rosbags_seen)
    assert (bag / 'bag.mcap.damaged').exists()


def _four_chunk_bag(path: Path) -> Path:
    """40 numbered messages on /a in four flushed chunks of ten."""
    types = rosbags_types()
    with BagWriter(path, flush_period_s=0) as writer:
        writer.add_topic('/a', 'std_msgs/msg/String')
        for i in range(40):
            msg = types.make('std_msgs/msg/String', data=f'{i:03d}' + 'y' * 200)
            writer.write('/a', T0 + i, msg)
            if i % 10 == 9:
                writer.flush()
    return path


def _flip(mcap: Path, at: int, count: int = 50) -> None:
    data = bytearray(mcap.read_bytes())
    for k in range(count):
        data[at + k] ^= 0xFF
    mcap.write_bytes(bytes(data))


def test_flipped_bytes_fail_their_crc_and_recovery_drops_the_chunk(tmp_path):
    bag = _four_chunk_bag(tmp_path / 'bag')
    mcap = bag / 'bag.mcap'
    _flip(mcap, mcap.read_bytes().index(b'y' * 200) + 50)  # inside the first chunk's messages
    with pytest.raises(DataError, match='checksum'):
        list(iter_messages(bag))
    report = recover_bag(bag)
    # The first chunk carried the only in-data schema and channel; the summary's copies
    # keep the other chunks' messages.
    assert (report.bad_chunks, report.messages, report.orphaned) == (1, 30, 0)
    assert not report.truncated
    assert [int(m.msg.data[:3]) for m in iter_messages(bag)] == list(range(10, 40))
    assert _mcap_count(bag) == 30


def test_flipped_bytes_make_eval_fail_with_one_line(tmp_path):
    from insmapper_ros.map_element import MapElement
    from msg_conversions.map_elements import elements_to_msg

    types = rosbags_types()
    bag = tmp_path / 'gt'
    element = MapElement(category=0, points_m=np.array([[0.0, 0.0], [5.0, 1.0]]), score=1.0)
    with BagWriter(bag, flush_period_s=0) as writer:
        writer.add_topic('/ground_truth/map_elements', 'insmapper_msgs/msg/MapElementArray')
        for k in range(6):
            writer.write('/ground_truth/map_elements', T0 + k,
                         elements_to_msg([element], types, T0 + k, 'base_link'))
    eval_cmd = [sys.executable, '-m', 'insmapper_ros.cli', 'eval', '--gt', str(bag),
                '--predictions', str(bag), '--pred-topic', '/ground_truth/map_elements']
    env = {**os.environ, 'PYTHONPATH': str(ROOT)}
    assert subprocess.run(eval_cmd, env=env, capture_output=True, timeout=120).returncode == 0
    mcap = bag / 'gt.mcap'
    _flip(mcap, mcap.read_bytes().index(b'base_link') + 20)
    result = subprocess.run(eval_cmd, env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 1, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and 'checksum' in lines[0] and 'bag-recover' in lines[0], lines


def test_a_file_cut_inside_a_chunk_keeps_the_complete_chunks(tmp_path):
    bag = _four_chunk_bag(tmp_path / 'bag')
    mcap = bag / 'bag.mcap'
    data = mcap.read_bytes()
    (bag / 'metadata.yaml').unlink()
    mcap.write_bytes(data[:data.index(b'025' + b'y' * 200)])  # inside the third chunk
    report = recover_bag(bag)
    assert report.truncated and (report.bad_chunks, report.messages) == (0, 20)
    assert [int(m.msg.data[:3]) for m in iter_messages(bag)] == list(range(20))
    assert (bag / 'bag.mcap.damaged').read_bytes() == data[:data.index(b'025' + b'y' * 200)]


def test_a_complete_bag_is_left_untouched(tmp_path, capsys):
    bag = _four_chunk_bag(tmp_path / 'bag')
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    assert recover_main([str(bag)]) == 0
    assert 'nothing to repair' in capsys.readouterr().out
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before


def test_an_empty_file_is_refused_with_its_name(tmp_path, capsys):
    (tmp_path / 'bag').mkdir()
    (tmp_path / 'bag' / 'bag.mcap').write_bytes(b'')
    assert recover_main([str(tmp_path / 'bag')]) == 1
    err = capsys.readouterr().err
    assert 'not an MCAP file' in err and 'bag.mcap' in err


def test_atomic_writer_never_leaves_a_partial_bag_under_its_name(tmp_path):
    types = rosbags_types()
    bag = tmp_path / 'bag'
    with BagWriter(bag) as writer:
        writer.add_topic('/a', 'std_msgs/msg/String')
        writer.write('/a', T0, types.make('std_msgs/msg/String', data='old'))
    with pytest.raises(RuntimeError, match='boom'), BagWriter(bag, overwrite=True) as writer:
        writer.add_topic('/a', 'std_msgs/msg/String')
        writer.write('/a', T0, types.make('std_msgs/msg/String', data='new'))
        assert [m.msg.data for m in iter_messages(bag)] == ['old']  # not replaced yet
        raise RuntimeError('boom')
    assert [m.msg.data for m in iter_messages(bag)] == ['old']
    assert sorted(p.name for p in tmp_path.iterdir()) == ['bag']  # no temporary left over


def test_recover_refuses_what_is_not_a_bag(tmp_path, capsys):
    assert recover_main([str(tmp_path)]) == 1
    assert 'one .mcap' in capsys.readouterr().err


def test_finished_bags_do_not_depend_on_the_wall_clock(tmp_path, monkeypatch):
    import insmapper_ros.bags.writer as writer_module

    clock = iter(range(0, 10**15, 10**10))  # each reading 10 s after the last
    monkeypatch.setattr(writer_module.time, 'monotonic_ns', lambda: next(clock))
    slow = _four_chunk_bag(tmp_path / 'slow' / 'bag')
    monkeypatch.undo()
    fast = _four_chunk_bag(tmp_path / 'fast' / 'bag')
    # An atomic bag ends a chunk only when it fills or on flush(): the same bytes however slow
    # the writer was (make-sample --check compares bytes).
    assert _chunk_count(slow) == 4
    assert (slow / 'bag.mcap').read_bytes() == (fast / 'bag.mcap').read_bytes()


def _chunk_count(bag: Path) -> int:
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        return len(make_reader(f).get_summary().chunk_indexes)
