"""A tiny hand-made world and its nuScenes-format dataset, shared by the nuScenes/bag tests.

The map has a curved two-lane road with a fork (so the lane graph has a lane connector and a
degree-3 vertex), dividers of three styles, a crossing and one drivable polygon. Images are
160x90 seeded noise (fast; the renderer is tested elsewhere).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from insmapper_ros.data.builtin_rigs import nuscenes_rig
from insmapper_ros.data.nuscenes_writer import write_nuscenes
from insmapper_ros.geometry import make_transform
from insmapper_ros.vector_map import Lane, PaintedLine, VectorMap
from insmapper_ros.world import EgoPose, World

START_NS = 1_533_151_603_547_590_000  # a nuScenes-like epoch stamp, whole microseconds


def _arc(n: int = 41) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)
    return np.stack([-40.0 + 140.0 * t, 6.0 * np.sin(np.pi * t)], axis=1)


def tiny_vector_map() -> VectorMap:
    centre = _arc()
    offset = np.array([0.0, 3.5])
    lane_a = centre + offset / 2
    return VectorMap(
        name='tiny',
        dividers=(
            PaintedLine(centre, 'solid', 'yellow', True),
            PaintedLine(centre + offset, 'dashed', 'white', False),
            PaintedLine(centre - offset * 2, 'solid', 'white', False),
        ),
        crossings=(np.array([[20.0, -8.0], [24.0, -8.0], [24.0, 14.0], [20.0, 14.0]]),),
        drivable_areas=(np.concatenate([centre - offset * 2, (centre + offset * 2)[::-1]]),),
        lanes=(
            Lane('a', lane_a, successors=('b', 'c')),
            Lane('b', np.array([lane_a[-1], lane_a[-1] + [12.0, 0.0]]), predecessors=('a',)),
            Lane('c', np.array([lane_a[-1], lane_a[-1] + [8.0, 3.0], lane_a[-1] + [12.0, 6.0]]),
                 predecessors=('a',)),
            Lane('d', (centre - offset / 2)[::-1]),
        ),
    )


def tiny_world(num_poses: int = 6) -> World:
    poses = []
    for i in range(num_poses):
        yaw = 0.05 * i
        rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        poses.append(EgoPose(START_NS + i * 500_000_000,
                             make_transform(rot, [-10.0 + 5.0 * i, 1.0 + 0.3 * i, 0.0])))
    return World('tiny', tiny_vector_map(), tuple(poses), nuscenes_rig(160, 90))


def noise_render(map_from_base: np.ndarray, camera, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed % (2 ** 32))
    return rng.integers(0, 256, (camera.height, camera.width, 3), dtype=np.uint8)


def write_tiny_dataset(root: Path, num_scenes: int = 2, sweeps_per_sample: int = 0,
                       num_poses: int = 6) -> World:
    world = tiny_world(num_poses)
    write_nuscenes(world, root, noise_render, num_scenes=num_scenes,
                   sweeps_per_sample=sweeps_per_sample, jpeg_quality=80)
    return world
