"""World-anchored noise: values hashed from integer cells of the ``map`` frame.

A point of the world gets the same noise value whichever texture or frame it is drawn in, which
keeps road shading, wear, shadows and roadside objects fixed along a drive.
"""

from __future__ import annotations

import cv2
import numpy as np

_GRAIN_TILE = 256  # side of the repeating fine-grain tile, texture pixels


def _splitmix(values: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser on uint64 arrays: a cheap, well-mixed integer hash."""
    z = values + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def cell_values(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """Hash integer cell indices (Ny,) x (Nx,) to a (Ny, Nx) float32 grid in [-1, 1]."""
    with np.errstate(over='ignore'):
        key = (iy.astype(np.int64).astype(np.uint64)[:, None] * np.uint64(0x100000001B3)
               ^ ix.astype(np.int64).astype(np.uint64)[None, :]
               ^ np.uint64(seed % (2 ** 63)) * np.uint64(0x9E3779B97F4A7C15))
        hashed = _splitmix(key)
    return ((hashed >> np.uint64(40)).astype(np.float32) / float(1 << 24)) * 2.0 - 1.0


def _axis_weights(start_m: float, count: int, resolution_m: float,
                  cell_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Smooth interpolation weights (count, n_cells) of pixel centres between cell nodes."""
    u = (start_m + np.arange(count) * resolution_m) / cell_m
    first = int(np.floor(u[0]))
    i = np.floor(u).astype(np.int64) - first
    f = u - np.floor(u)
    f = f * f * (3.0 - 2.0 * f)  # smoothstep hides the grid of plain bilinear value noise
    n_cells = int(i[-1]) + 2
    weights = np.zeros((count, n_cells), dtype=np.float32)
    rows = np.arange(count)
    weights[rows, i] = 1.0 - f
    weights[rows, i + 1] = f
    return weights, np.arange(first, first + n_cells)


def world_noise(origin_xy: np.ndarray, shape: tuple[int, int], resolution_m: float,
                cell_m: float, seed: int) -> np.ndarray:
    """World-anchored smooth value noise on a texture grid.

    Node values are hashed from the integer cell index ``floor(map_xy / cell_m)`` and the seed,
    then interpolated with separable smoothstep weights (two small matrix products), so the value
    at a map point does not depend on where the texture happens to start.

    Args:
        origin_xy: (2,) map x, y of the centre of texture pixel (0, 0), metres.
        shape: (rows, cols) of the texture.
        resolution_m: metres per texture pixel.
        cell_m: noise feature size, metres.
        seed: noise seed.

    Returns:
        (rows, cols) float32 in [-1, 1].
    """
    wx, ix = _axis_weights(float(origin_xy[0]), shape[1], resolution_m, cell_m)
    wy, iy = _axis_weights(float(origin_xy[1]), shape[0], resolution_m, cell_m)
    grid = cell_values(ix, iy, seed)
    # (rows, ny) @ (ny, nx) @ (nx, cols) -> (rows, cols). cv2.gemm rather than numpy's BLAS,
    # whose thread pool costs more than these small products on a busy machine.
    return cv2.gemm(cv2.gemm(wy, grid, 1.0, None, 0.0), wx, 1.0, None, 0.0,
                    flags=cv2.GEMM_2_T)


def grain_tile(origin_px: tuple[int, int], shape: tuple[int, int], seed: int) -> np.ndarray:
    """Fine grain in [-1, 1]: a repeating tile indexed by absolute texture pixel (anchored)."""
    tile = np.random.default_rng(seed).uniform(-1.0, 1.0, (_GRAIN_TILE, _GRAIN_TILE))
    tile = np.roll(tile.astype(np.float32), (-origin_px[1], -origin_px[0]), axis=(0, 1))
    reps = (shape[0] // _GRAIN_TILE + 1, shape[1] // _GRAIN_TILE + 1)
    return np.tile(tile, reps)[:shape[0], :shape[1]]
