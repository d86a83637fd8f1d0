from insmapper_ros.node.diagnostics import (
    OK,
    WARN,
    HealthSnapshot,
    build_entries,
    entries_to_msg,
    silent_cameras,
    values_of,
)
from insmapper_ros.online.stats import LatencySummary
from msg_conversions.types import rosbags_types

CAMS = ('cam_front', 'cam_back')
NAN = float('nan')


def snapshot(**changes):
    base = dict(
        cameras=CAMS, input_rate_hz={'cam_front': 12.0, 'cam_back': 12.0},
        last_image_age_s={'cam_front': 0.05, 'cam_back': 0.05}, silent_after_s=1.0,
        sets_formed=10, sets_failed=0, waiting_for=(), late={'cam_front': 0, 'cam_back': 1},
        last_failure='', faults={}, sets_dropped=2, sets_skipped=0, outputs=8,
        output_rate_hz=11.5, latency=LatencySummary(8, 40.0, 55.0, 60.0, 42.0),
        model_time=LatencySummary(8, 30.0, 35.0, 36.0, 31.0), model_device='cpu',
        model_description='checkpoint x.safetensors')
    base.update(changes)
    return HealthSnapshot(**base)


def by_suffix(entries, suffix):
    return next(e for e in entries if e.name.endswith(suffix))


def test_healthy_node_is_ok_and_reports_latency_and_drops():
    entries = build_entries(snapshot(), 'insmapper_node')
    assert [e.name for e in entries] == ['insmapper_node: synchronisation',
                                         'insmapper_node: inputs', 'insmapper_node: inference']
    assert all(e.level == OK for e in entries)
    inference = dict(by_suffix(entries, 'inference').values)
    assert inference['latency_p50_ms'] == '40.0'
    assert inference['latency_p95_ms'] == '55.0'
    assert inference['latency_max_ms'] == '60.0'
    assert inference['sets_dropped'] == '2'
    assert inference['model_device'] == 'cpu'
    sync = dict(by_suffix(entries, 'synchronisation').values)
    assert sync['late/cam_back'] == '1'


def test_silent_and_never_seen_cameras_warn_and_are_named():
    snap = snapshot(last_image_age_s={'cam_front': 0.1, 'cam_back': 3.0},
                    waiting_for=('cam_back',))
    assert silent_cameras(snap) == ('cam_back',)
    entries = build_entries(snap, 'n')
    inputs = by_suffix(entries, 'inputs')
    assert inputs.level == WARN and 'cam_back' in inputs.message
    sync = by_suffix(entries, 'synchronisation')
    assert sync.level == WARN and sync.message == 'waiting for cam_back'
    never = snapshot(last_image_age_s={'cam_front': 0.1, 'cam_back': None})
    assert silent_cameras(never) == ('cam_back',)
    assert dict(by_suffix(build_entries(never, 'n'), 'inputs').values)[
        'last_image_age_s/cam_back'] == 'never'


def test_recent_faults_warn_and_counters_are_listed():
    snap = snapshot(faults={'fault/decode/cam_back': 3},
                    recent_faults={'fault/decode/cam_back': 1})
    inputs = by_suffix(build_entries(snap, 'n'), 'inputs')
    assert inputs.level == WARN and 'fault/decode/cam_back' in inputs.message
    assert dict(inputs.values)['fault/decode/cam_back'] == '3'
    calm = by_suffix(build_entries(snapshot(faults={'fault/decode/cam_back': 3}), 'n'), 'inputs')
    assert calm.level == OK


def test_no_output_yet_warns_with_nan_latency():
    empty = LatencySummary(0, NAN, NAN, NAN, NAN)
    inference = by_suffix(build_entries(snapshot(outputs=0, latency=empty, model_time=empty),
                                        'n'), 'inference')
    assert inference.level == WARN and inference.message == 'no output yet'
    assert dict(inference.values)['latency_p50_ms'] == 'n/a'


def test_message_round_trip_with_rosbags_types():
    types = rosbags_types()
    entries = build_entries(snapshot(), 'insmapper_node')
    msg = entries_to_msg(entries, types, 1_500_000_000, 'insmapper_node')
    assert msg.header.stamp.sec == 1 and msg.header.stamp.nanosec == 500_000_000
    assert [s.name for s in msg.status] == [e.name for e in entries]
    assert values_of(msg.status[2])['outputs'] == '8'
    raw = types.typestore.serialize_cdr(msg, 'diagnostic_msgs/msg/DiagnosticArray')
    back = types.typestore.deserialize_cdr(raw, 'diagnostic_msgs/msg/DiagnosticArray')
    assert back.status[0].hardware_id == 'insmapper_node'
