"""Sky and distant skyline for synthetic frames: what camera rays that miss the ground see.

The sky is a vertical gradient from a hazy horizon to a blue zenith. A skyline of blocks
(buildings, tree lines) surrounds the scene just beyond the drawn ground; its profile is a
function of azimuth in the ``map`` frame, drawn once per scene, so it stays put while the ego
turns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from insmapper_ros.data.appearance import SceneAppearance

_SKYLINE_BINS = 2048  # azimuth resolution of the skyline profile


@dataclass(frozen=True)
class Skyline:
    """Skyline profile over the full circle of azimuths.

    Attributes:
        tops: (_SKYLINE_BINS,) float32 tan of the top elevation per azimuth bin (< 0: no block).
        shade: (_SKYLINE_BINS,) float32 brightness factor of each block.
    """

    tops: np.ndarray
    shade: np.ndarray


def sample_skyline(rng: np.random.Generator, style: SceneAppearance) -> Skyline:
    """Draw a skyline of 20-60 blocks, about a quarter of them gaps of open sky."""
    cuts = np.sort(rng.uniform(0.0, 1.0, rng.integers(20, 60)))
    block = np.searchsorted(cuts, np.linspace(0.0, 1.0, _SKYLINE_BINS, endpoint=False))
    heights = style.skyline_height * rng.uniform(0.2, 1.6, len(cuts) + 1)
    heights[rng.random(len(cuts) + 1) < 0.25] = -1.0
    shade = rng.uniform(0.6, 1.3, len(cuts) + 1)
    return Skyline(heights[block].astype(np.float32), shade[block].astype(np.float32))


def render_sky(dir_x: np.ndarray, dir_y: np.ndarray, sine: np.ndarray, style: SceneAppearance,
               skyline: Skyline, skyline_base: float) -> np.ndarray:
    """Sky colour for a block of rays.

    Args:
        dir_x: (h, W) float32 ray direction x in the ``map`` frame (any positive scale).
        dir_y: (h, W) float32 ray direction y in the ``map`` frame (same scale).
        sine: (h, W) float32 sine of each ray's elevation above the ground plane.
        style: scene colours.
        skyline: the scene's skyline.
        skyline_base: tan of the elevation where the skyline blocks start (<= 0, below the
            horizon, where the drawn ground ends).

    Returns:
        (h, W, 3) float32 RGB in [0, 255].
    """
    zenith = style.sky_zenith_rgb.astype(np.float32)
    horizon = style.sky_horizon_rgb.astype(np.float32)
    up = np.clip(sine * 2.5, 0.0, 1.0) ** 0.8
    image = horizon + up[..., None] * (zenith - horizon)
    bins = ((np.arctan2(dir_y, dir_x) + np.pi) * (_SKYLINE_BINS / (2 * np.pi))).astype(np.int32)
    bins %= _SKYLINE_BINS
    tan_elevation = sine / np.sqrt(np.maximum(1.0 - sine * sine, 1e-6))
    solid = (tan_elevation > skyline_base) & (tan_elevation < skyline.tops[bins])
    building = style.skyline_rgb.astype(np.float32) * skyline.shade[bins][..., None]
    return np.where(solid[..., None], building, image)
