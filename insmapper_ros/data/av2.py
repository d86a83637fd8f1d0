"""Argoverse 2 source: map JSON, ego poses, calibration and ground height -> a World (ROS-free).

Reads the real Argoverse 2 on-disk formats with json and pyarrow only (no av2 package):

- ``log_map_archive_*.json``: ``drivable_areas`` -> drivable surface (class boundary); lane
  boundaries whose mark type is not ``NONE`` -> dividers (style, colour, double from the mark
  type; a boundary shared by two lanes is kept once); ``pedestrian_crossings`` (edge1, edge2)
  -> polygon ``edge1 + reversed(edge2)`` as av2's ``PedestrianCrossing.polygon``; lane segments
  -> lanes whose centre is the mean of the left and right boundaries resampled to the same
  number of points (av2 ``compute_midpoint_line``), every lane type (vehicle, bike, bus) kept,
  linked by successors / predecessors.
- ``city_SE3_egovehicle.feather``: city <- egovehicle poses (qw qx qy qz, tx_m ty_m tz_m).
- ``calibration/intrinsics.feather`` + ``egovehicle_SE3_sensor.feather``: the ring cameras.
  Distortion (k1, k2, k3) is ignored: images are assumed rectified.
- ``*_ground_height_surface____*.npy`` + ``*___img_Sim2_city.json``: ground height raster,
  raster = s * (R @ city + t), 0.3 m cells, indexed [row = y, col = x] as in av2's
  ``GroundHeightLayer``.
- motion-forecasting ``scenario_*.parquet``: the AV's track (``track_id == 'AV'``) is the ego
  trajectory, heading from the track's ``heading``, z = 0, 10 Hz stamps from
  ``start_timestamp`` to ``end_timestamp``.

The map frame of the resulting world is the AV2 city frame; base_link is the AV2 egovehicle
frame (rear axle, z up). Its origin is about 0.32 m above the ground raster in the sensor logs
(measured on both), not at ground level as in the procedural worlds; ground truth is 2-D and
does not care, the model's pillar heights see a 0.3 m shift.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow.feather as feather
import pyarrow.parquet as parquet

from insmapper_ros.data.builtin_rigs import av2_ring_rig
from insmapper_ros.data.lane_graph import touching_chains
from insmapper_ros.errors import CalibrationError, DataError
from insmapper_ros.geometry import make_transform, quaternion_to_rotation
from insmapper_ros.polyline import drop_repeated_points, resample_polyline
from insmapper_ros.rig import AV2_RING_CAMERAS, CameraModel, Rig
from insmapper_ros.vector_map import Lane, PaintedLine, VectorMap
from insmapper_ros.world import EgoPose, World

AV2_DEFAULT_CALIBRATION_LOG = '7fab2350-7eaf-3b7e-a39d-6937a4c1bede'
_CENTER_SPACING_M = 1.0


def _read_json(path: Path) -> dict:
    try:
        with open(path, encoding='utf-8') as f:
            return json.load(f)
    except FileNotFoundError as err:
        raise DataError(f'AV2 file not found: {path}') from err
    except (OSError, json.JSONDecodeError) as err:
        raise DataError(f'cannot read AV2 JSON {path}: {err}') from err


def _read_table(path: Path, columns: list[str]) -> dict[str, list]:
    """Columns of a feather / parquet file as lists; DataError naming the path otherwise."""
    path = Path(path)
    try:
        reader = parquet.read_table if path.suffix == '.parquet' else feather.read_table
        table = reader(str(path))
    except FileNotFoundError as err:
        raise DataError(f'AV2 file not found: {path}') from err
    except Exception as err:  # pyarrow raises ArrowInvalid / OSError variants
        raise DataError(f'cannot read AV2 table {path}: {err}') from err
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise DataError(f'AV2 table {path} lacks columns {missing}; has {table.column_names}')
    return {c: table.column(c).to_pylist() for c in columns}


def _xy(points: list[dict], path: Path, what: str) -> np.ndarray:
    try:
        return np.array([[p['x'], p['y']] for p in points], dtype=np.float64).reshape(-1, 2)
    except (KeyError, TypeError) as err:
        raise DataError(f'{path}: malformed points in {what}') from err


def mark_style(mark_type: str) -> tuple[str, str, bool]:
    """AV2 lane mark type -> (style, colour, double), e.g. ``DOUBLE_SOLID_YELLOW``.

    ``DASH_SOLID_*`` / ``SOLID_DASH_*`` (a solid and a dashed stroke) count as double and
    solid. Colours other than yellow (white, blue) map to white.
    """
    parts = mark_type.upper().split('_')
    double = parts[0] == 'DOUBLE' or ('SOLID' in parts and ('DASH' in parts or 'DASHED' in parts))
    style = 'solid' if 'SOLID' in parts else 'dashed'
    color = 'yellow' if 'YELLOW' in parts else 'white'
    return style, color, double


def _boundary_key(points: np.ndarray) -> tuple:
    """Direction-free key of a polyline, rounded to 1 cm, to find shared lane boundaries."""
    fwd = tuple(np.round(points, 2).ravel().tolist())
    bwd = tuple(np.round(points[::-1], 2).ravel().tolist())
    return min(fwd, bwd)


def lane_center(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Mean of the two boundaries resampled to the same number of points, (N, 2) metres."""
    length = max(float(np.linalg.norm(np.diff(b, axis=0), axis=1).sum()) for b in (left, right))
    n = max(len(left), len(right), int(np.ceil(length / _CENTER_SPACING_M)) + 1, 2)
    return 0.5 * (resample_polyline(left, n) + resample_polyline(right, n))


def _merge_dividers(pieces: list[np.ndarray], styles: list[tuple[str, str, bool]],
                    ) -> list[PaintedLine]:
    """Join lane-segment boundaries end to end into whole painted lines.

    AV2 cuts every boundary at every lane segment; MapTRv2's AV2 converter joins them through
    the lane graph (``get_path``). Here boundaries whose end points coincide are chained
    through degree-2 vertices (:func:`touching_chains`), and a chain is cut where the paint
    changes so each :class:`PaintedLine` has one style.
    """
    out = []
    for chain in touching_chains(pieces):
        run: list[np.ndarray] = []
        for n, (edge, rev) in enumerate(chain):
            run.append(pieces[edge][::-1] if rev else pieces[edge])
            last = n + 1 == len(chain)
            if last or styles[chain[n + 1][0]] != styles[edge]:
                style, color, double = styles[edge]
                points = drop_repeated_points(np.concatenate(run, axis=0), 1e-6)
                out.append(PaintedLine(points=points, style=style, color=color, double=double))
                run = []
    return out


def load_av2_map(map_json_path: str | Path) -> VectorMap:
    """Read an AV2 ``log_map_archive_*.json`` into a :class:`VectorMap` (city frame, metres).

    Raises:
        DataError: naming the path when the file is missing or malformed.
    """
    path = Path(map_json_path)
    data = _read_json(path)
    try:
        segments = data['lane_segments']
        crossings_raw = data['pedestrian_crossings']
        areas_raw = data['drivable_areas']
    except KeyError as err:
        raise DataError(f'AV2 map {path} lacks the key {err}') from err
    drivable = []
    for area_id, area in areas_raw.items():
        ring = _xy(area.get('area_boundary', []), path, f'drivable area {area_id}')
        if len(ring) >= 2 and np.allclose(ring[0], ring[-1]):
            ring = ring[:-1]
        if len(ring) >= 3:
            drivable.append(ring)
    crossings = []
    for cid, crossing in crossings_raw.items():
        try:
            edge1 = _xy(crossing['edge1'], path, f'crossing {cid}')
            edge2 = _xy(crossing['edge2'], path, f'crossing {cid}')
        except KeyError as err:
            raise DataError(f'AV2 map {path}: crossing {cid} lacks {err}') from err
        crossings.append(np.concatenate([edge1, edge2[::-1]], axis=0))
    pieces, styles, seen, lanes = [], [], set(), []
    for sid, seg in segments.items():
        try:
            left = _xy(seg['left_lane_boundary'], path, f'lane segment {sid}')
            right = _xy(seg['right_lane_boundary'], path, f'lane segment {sid}')
            marks = (seg['left_lane_mark_type'], seg['right_lane_mark_type'])
            succ, pred = seg.get('successors') or [], seg.get('predecessors') or []
        except KeyError as err:
            raise DataError(f'AV2 map {path}: lane segment {sid} lacks {err}') from err
        if len(left) < 2 or len(right) < 2:
            raise DataError(f'AV2 map {path}: lane segment {sid} has a boundary with < 2 points')
        for boundary, mark in zip((left, right), marks, strict=True):
            key = _boundary_key(boundary)
            if mark == 'NONE' or key in seen:
                continue
            seen.add(key)
            pieces.append(boundary)
            styles.append(mark_style(mark))
        lanes.append(Lane(id=str(sid), centerline=lane_center(left, right),
                          successors=tuple(str(s) for s in succ),
                          predecessors=tuple(str(p) for p in pred)))
    return VectorMap(name=path.stem, dividers=tuple(_merge_dividers(pieces, styles)),
                     crossings=tuple(crossings),
                     drivable_areas=tuple(drivable), lanes=tuple(lanes))


def load_av2_poses(feather_path: str | Path) -> list[EgoPose]:
    """All ``city_SE3_egovehicle.feather`` rows as poses, sorted by ``timestamp_ns``.

    Raises:
        DataError: naming the path when the file is missing, lacks columns or is empty.
    """
    cols = ['timestamp_ns', 'qw', 'qx', 'qy', 'qz', 'tx_m', 'ty_m', 'tz_m']
    table = _read_table(Path(feather_path), cols)
    if not table['timestamp_ns']:
        raise DataError(f'AV2 pose table {feather_path} is empty')
    order = np.argsort(np.asarray(table['timestamp_ns'], dtype=np.int64), kind='stable')
    poses = []
    for i in order:
        q = [table[c][i] for c in ('qw', 'qx', 'qy', 'qz')]
        t = [table[c][i] for c in ('tx_m', 'ty_m', 'tz_m')]
        poses.append(EgoPose(stamp_ns=int(table['timestamp_ns'][i]),
                             map_from_base=make_transform(quaternion_to_rotation(q), t)))
    return poses


def load_av2_scenario_poses(parquet_path: str | Path) -> list[EgoPose]:
    """The AV's track of a motion-forecasting scenario as poses (heading from the track, z 0).

    Raises:
        DataError: naming the path when the file is missing or has no ``AV`` track.
    """
    cols = ['track_id', 'timestep', 'position_x', 'position_y', 'heading', 'start_timestamp',
            'end_timestamp', 'num_timestamps']
    table = _read_table(Path(parquet_path), cols)
    rows = [i for i, tid in enumerate(table['track_id']) if tid == 'AV']
    if not rows:
        raise DataError(f'AV2 scenario {parquet_path} has no track with track_id "AV"')
    rows.sort(key=lambda i: table['timestep'][i])
    start, end = float(table['start_timestamp'][rows[0]]), float(table['end_timestamp'][rows[0]])
    count = int(table['num_timestamps'][rows[0]])
    step_ns = (end - start) / max(count - 1, 1)
    poses = []
    for i in rows:
        yaw = float(table['heading'][i])
        c, s = np.cos(yaw), np.sin(yaw)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        translation = [table['position_x'][i], table['position_y'][i], 0.0]
        stamp = int(round(start + table['timestep'][i] * step_ns))
        poses.append(EgoPose(stamp_ns=stamp, map_from_base=make_transform(rotation, translation)))
    return poses


def load_av2_rig(calibration_dir: str | Path,
                 cameras: tuple[str, ...] = AV2_RING_CAMERAS) -> Rig:
    """The cameras of an AV2 ``calibration/`` folder, in the order of ``cameras``.

    Raises:
        DataError: when a file is missing or malformed.
        CalibrationError: when a requested camera is absent from either file.
    """
    folder = Path(calibration_dir)
    intr = _read_table(folder / 'intrinsics.feather',
                       ['sensor_name', 'fx_px', 'fy_px', 'cx_px', 'cy_px', 'width_px',
                        'height_px'])
    extr = _read_table(folder / 'egovehicle_SE3_sensor.feather',
                       ['sensor_name', 'qw', 'qx', 'qy', 'qz', 'tx_m', 'ty_m', 'tz_m'])
    intr_row = {n: i for i, n in enumerate(intr['sensor_name'])}
    extr_row = {n: i for i, n in enumerate(extr['sensor_name'])}
    models = []
    for name in cameras:
        if name not in intr_row or name not in extr_row:
            raise CalibrationError(f'camera {name!r} missing from {folder}; intrinsics list '
                                   f'{sorted(intr_row)}, extrinsics list {sorted(extr_row)}')
        i, e = intr_row[name], extr_row[name]
        k = np.array([[intr['fx_px'][i], 0.0, intr['cx_px'][i]],
                      [0.0, intr['fy_px'][i], intr['cy_px'][i]], [0.0, 0.0, 1.0]])
        q = [extr[c][e] for c in ('qw', 'qx', 'qy', 'qz')]
        t = [extr[c][e] for c in ('tx_m', 'ty_m', 'tz_m')]
        models.append(CameraModel(name=name, intrinsics=k, width=int(intr['width_px'][i]),
                                  height=int(intr['height_px'][i]),
                                  base_from_optical=make_transform(quaternion_to_rotation(q), t)))
    return Rig(name='av2_ring', cameras=tuple(models))


def load_av2_ground_height(map_dir: str | Path) -> Callable[[np.ndarray], np.ndarray]:
    """Ground height of a log's map folder as a function of city x, y.

    NaN cells of the raster (off-road) take the value of the nearest valid cell and points off
    the raster take the nearest border cell, so the function is finite everywhere.

    Returns:
        ``height(points_xy: (N, 2) city metres) -> (N,) float64 metres``.

    Raises:
        DataError: when the raster or its Sim2 JSON is missing, malformed or all NaN.
    """
    from scipy.ndimage import distance_transform_edt

    folder = Path(map_dir)
    rasters = sorted(folder.glob('*_ground_height_surface____*.npy'))
    sims = sorted(folder.glob('*___img_Sim2_city.json'))
    if not rasters or not sims:
        raise DataError(f'no ground height raster / Sim2 JSON in {folder}')
    try:
        raster = np.load(rasters[0]).astype(np.float64)
    except (OSError, ValueError) as err:
        raise DataError(f'cannot read ground height raster {rasters[0]}: {err}') from err
    sim = _read_json(sims[0])
    try:
        rot = np.asarray(sim['R'], dtype=np.float64).reshape(2, 2)
        trans = np.asarray(sim['t'], dtype=np.float64).reshape(2)
        scale = float(sim['s'])
    except (KeyError, ValueError) as err:
        raise DataError(f'malformed Sim2 JSON {sims[0]}: {err}') from err
    invalid = ~np.isfinite(raster)
    if raster.ndim != 2 or invalid.all():
        raise DataError(f'ground height raster {rasters[0]} is not a 2-D array with values')
    if invalid.any():
        idx = distance_transform_edt(invalid, return_distances=False, return_indices=True)
        raster = raster[tuple(idx)]

    def height(points_xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
        img = (xy @ rot.T + trans) * scale
        col = np.clip(img[:, 0].astype(np.int64), 0, raster.shape[1] - 1)
        row = np.clip(img[:, 1].astype(np.int64), 0, raster.shape[0] - 1)
        return raster[row, col]

    return height


def sample_poses(poses: list[EgoPose], interval_s: float) -> list[EgoPose]:
    """Poses nearest to t0, t0 + interval, ... up to the last stamp (no repeats)."""
    if interval_s <= 0:
        raise DataError(f'sample interval must be > 0 s, got {interval_s}')
    stamps = np.array([p.stamp_ns for p in poses], dtype=np.int64)
    targets = np.arange(stamps[0], stamps[-1] + 1, int(round(interval_s * 1e9)), dtype=np.int64)
    picked = []
    for target in targets:
        j = int(np.searchsorted(stamps, target))
        if j > 0 and (j == len(stamps) or target - stamps[j - 1] <= stamps[j] - target):
            j -= 1
        if not picked or picked[-1] != j:
            picked.append(j)
    return [poses[j] for j in picked]


def _find_one(folder: Path, patterns: tuple[str, ...]) -> Path | None:
    for pattern in patterns:
        hits = sorted(folder.glob(pattern))
        if hits:
            return hits[0]
    return None


def load_av2_log(log_dir: str | Path, calibration_dir: str | Path | None = None,
                 sample_interval_s: float = 0.5) -> World:
    """A World from one AV2 log folder (sensor log or motion-forecasting scenario).

    Args:
        log_dir: the log folder (``map/`` + ``city_SE3_egovehicle.feather``, or a
            ``log_map_archive_*.json`` + ``scenario_*.parquet``).
        calibration_dir: calibration to use; default the log's own ``calibration/``, else
            that of the sibling log 7fab2350, else the built-in copy (:func:`av2_ring_rig`).
        sample_interval_s: keyframe spacing, seconds.

    Raises:
        DataError: naming the folder when the map or the trajectory is missing.
    """
    folder = Path(log_dir)
    if not folder.is_dir():
        raise DataError(f'AV2 log folder not found: {folder}')
    map_json = _find_one(folder, ('map/log_map_archive_*.json', 'log_map_archive_*.json'))
    if map_json is None:
        raise DataError(f'no log_map_archive_*.json in {folder} or {folder / "map"}')
    vector_map = load_av2_map(map_json)
    scenario = _find_one(folder, ('scenario_*.parquet',))
    if (folder / 'city_SE3_egovehicle.feather').is_file():
        poses = load_av2_poses(folder / 'city_SE3_egovehicle.feather')
    elif scenario is not None:
        poses = load_av2_scenario_poses(scenario)
    else:
        raise DataError(f'no city_SE3_egovehicle.feather or scenario_*.parquet in {folder}')
    if calibration_dir is None:
        own = folder / 'calibration'
        sibling = folder.parent / AV2_DEFAULT_CALIBRATION_LOG / 'calibration'
        calibration_dir = own if own.is_dir() else sibling if sibling.is_dir() else None
    rig = av2_ring_rig() if calibration_dir is None else load_av2_rig(calibration_dir)
    ground = None
    if (folder / 'map').is_dir() and _find_one(folder / 'map', ('*_ground_height_surface*',)):
        ground = load_av2_ground_height(folder / 'map')
    return World(name=folder.name, vector_map=vector_map,
                 poses=tuple(sample_poses(poses, sample_interval_s)), rig=rig,
                 ground_height=ground)
