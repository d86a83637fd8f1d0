"""The node's ``/diagnostics`` content: three statuses built from a health snapshot.

ROS-free until :func:`entries_to_msg`, which builds ``diagnostic_msgs/DiagnosticArray`` through a
``types`` object (rclpy or rosbags classes), so the content is unit-tested without a graph.

Statuses (names prefixed with the node name):

- ``synchronisation``: sets formed / failed, cameras holding sets up, late messages per camera;
- ``inputs``: per camera rate, age of the last image, fault counters
  ``fault/<kind>/<camera>``; a camera with no image for ``silent_after_s`` is named silent;
- ``inference``: output rate, latency (last image receipt -> publish) p50 / p95 / max, model
  time, dropped (latest-wins) and skipped (bad input) sets, model device and weights, and how
  many nodes share this node's name (WARN when more than one); for MapTR's models also
  ``bev_frame`` (where the BEV frame comes from) and ``can_bus`` (``zeros``, ``odometry``,
  ``imu`` or ``odometry+imu``: the source of the last set's can_bus vector).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from insmapper_ros.online.stats import LatencySummary
from msg_conversions.time import make_header

OK, WARN, ERROR = 0, 1, 2


@dataclass(frozen=True)
class HealthSnapshot:
    """Everything the diagnostics report, sampled at one instant.

    Attributes:
        cameras: camera names.
        input_rate_hz: images per second per camera.
        last_image_age_s: seconds since each camera's last image (None: never received).
        silent_after_s: age beyond which a camera counts as silent.
        sets_formed: synchronised sets formed.
        sets_failed: reference images that never formed a set.
        waiting_for: cameras holding up the newest pending set.
        late: messages dropped as late, per camera.
        last_failure: reason of the last failed set ('' if none).
        faults: fault counters ``fault/<kind>/<camera>`` -> count.
        sets_dropped: sets replaced while waiting for the worker (latest wins).
        sets_skipped: sets skipped for bad input.
        outputs: outputs published.
        output_rate_hz: outputs per second.
        latency: last image receipt -> publish, ms.
        model_time: model ``predict`` time, ms.
        model_device: torch device.
        model_description: checkpoint path or fresh-weights note.
        recent_faults: fault counters since the last report (non-zero ones only).
        same_name_nodes: nodes in the graph with this node's name, itself included.
        can_bus: source of the last can_bus vector (:data:`insmapper_ros.online.can_bus.
            SOURCES`); '' for a model without the can_bus input.
        bev_frame: where the model's BEV frame comes from, e.g. ``default (nuscenes_lidar)``.
    """

    cameras: tuple[str, ...]
    input_rate_hz: dict[str, float]
    last_image_age_s: dict[str, float | None]
    silent_after_s: float
    sets_formed: int
    sets_failed: int
    waiting_for: tuple[str, ...]
    late: dict[str, int]
    last_failure: str
    faults: dict[str, int]
    sets_dropped: int
    sets_skipped: int
    outputs: int
    output_rate_hz: float
    latency: LatencySummary
    model_time: LatencySummary
    model_device: str
    model_description: str
    recent_faults: dict[str, int] = field(default_factory=dict)
    same_name_nodes: int = 1
    can_bus: str = ''
    bev_frame: str = ''


@dataclass(frozen=True)
class DiagnosticEntry:
    """One ``diagnostic_msgs/DiagnosticStatus``."""

    name: str
    level: int
    message: str
    values: tuple[tuple[str, str], ...]


def _ms(value: float) -> str:
    return 'n/a' if math.isnan(value) else f'{value:.1f}'


def silent_cameras(snapshot: HealthSnapshot) -> tuple[str, ...]:
    """Cameras with no image yet or none for ``silent_after_s``, in camera order."""
    return tuple(c for c in snapshot.cameras
                 if snapshot.last_image_age_s.get(c) is None
                 or snapshot.last_image_age_s[c] > snapshot.silent_after_s)


def build_entries(snapshot: HealthSnapshot, node_name: str) -> list[DiagnosticEntry]:
    """The three statuses of ``snapshot``; ``recent_faults`` (since the last report) set WARN."""
    silent = silent_cameras(snapshot)
    sync_level = WARN if snapshot.waiting_for or silent else OK
    sync_msg = ('waiting for ' + ', '.join(snapshot.waiting_for) if snapshot.waiting_for
                else 'ok')
    sync_values = [('sets_formed', str(snapshot.sets_formed)),
                   ('sets_failed', str(snapshot.sets_failed)),
                   ('waiting_for', ','.join(snapshot.waiting_for)),
                   ('last_failure', snapshot.last_failure)]
    sync_values += [(f'late/{c}', str(snapshot.late.get(c, 0))) for c in snapshot.cameras]

    in_values = [('silent', ','.join(silent))]
    for cam in snapshot.cameras:
        age = snapshot.last_image_age_s.get(cam)
        in_values.append((f'rate_hz/{cam}', f'{snapshot.input_rate_hz.get(cam, 0.0):.2f}'))
        in_values.append((f'last_image_age_s/{cam}', 'never' if age is None else f'{age:.2f}'))
    in_values += [(name, str(count)) for name, count in sorted(snapshot.faults.items())]
    if silent:
        in_level, in_msg = WARN, 'silent: ' + ', '.join(silent)
    elif snapshot.recent_faults:
        in_level = WARN
        in_msg = 'bad input: ' + ', '.join(f'{k} x{v}'
                                           for k, v in sorted(snapshot.recent_faults.items()))
    else:
        in_level, in_msg = OK, 'ok'

    lat, model = snapshot.latency, snapshot.model_time
    inf_values = (('outputs', str(snapshot.outputs)),
                  ('output_rate_hz', f'{snapshot.output_rate_hz:.2f}'),
                  ('latency_p50_ms', _ms(lat.p50_ms)),
                  ('latency_p95_ms', _ms(lat.p95_ms)),
                  ('latency_max_ms', _ms(lat.max_ms)),
                  ('model_p50_ms', _ms(model.p50_ms)),
                  ('sets_dropped', str(snapshot.sets_dropped)),
                  ('sets_skipped', str(snapshot.sets_skipped)),
                  ('model_device', snapshot.model_device),
                  ('model', snapshot.model_description),
                  ('same_name_nodes', str(snapshot.same_name_nodes)))
    if snapshot.bev_frame:
        inf_values += (('bev_frame', snapshot.bev_frame),)
    if snapshot.can_bus:
        inf_values += (('can_bus', snapshot.can_bus),)
    inf_msg = (f'{snapshot.output_rate_hz:.1f} Hz, latency p50 {_ms(lat.p50_ms)} ms'
               if snapshot.outputs else 'no output yet')
    inf_level = OK if snapshot.outputs else WARN
    if snapshot.same_name_nodes > 1:
        inf_level = WARN
        inf_msg = f'{snapshot.same_name_nodes} nodes share this name; {inf_msg}'

    return [
        DiagnosticEntry(f'{node_name}: synchronisation', sync_level, sync_msg,
                        tuple(sync_values)),
        DiagnosticEntry(f'{node_name}: inputs', in_level, in_msg, tuple(in_values)),
        DiagnosticEntry(f'{node_name}: inference', inf_level, inf_msg, inf_values),
    ]


def entries_to_msg(entries: list[DiagnosticEntry], types: Any, stamp_ns: int,
                   hardware_id: str) -> Any:
    """Entries -> ``diagnostic_msgs/msg/DiagnosticArray`` stamped ``stamp_ns``."""
    statuses = []
    for entry in entries:
        values = [types.make('diagnostic_msgs/msg/KeyValue', key=k, value=v)
                  for k, v in entry.values]
        level = bytes([entry.level]) if types.backend == 'rclpy' else entry.level
        statuses.append(types.make('diagnostic_msgs/msg/DiagnosticStatus', level=level,
                                   name=entry.name, message=entry.message,
                                   hardware_id=hardware_id, values=values))
    return types.make('diagnostic_msgs/msg/DiagnosticArray',
                      header=make_header(types, stamp_ns, ''), status=statuses)


def values_of(status: Any) -> dict[str, str]:
    """``DiagnosticStatus.values`` as a dict, for readers of /diagnostics (the replay tool).

    Args:
        status: a ``diagnostic_msgs/msg/DiagnosticStatus`` (either backend).

    Returns:
        key -> value of its ``values``.
    """
    return {kv.key: kv.value for kv in status.values}
