"""Sky and distant skyline for synthetic frames: what camera rays that miss the ground see.

The sky is a vertical gradient from a hazy horizon to a blue zenith. A skyline of blocks
(buildings, tree lines) surrounds the scene just beyond the drawn ground; its profile is a
function of azimuth in the ``map`` frame, drawn once per scene, so it stays put while the ego
turns. Clouds also shade the ground: :func:`cloud_shadows` gives a per-frame shadow map the
renderer drapes over the ground texture.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from insmapper_ros.render.appearance import FrameLighting, SceneAppearance
from insmapper_ros.render.noise import world_noise
from insmapper_ros.render.texture import GroundTexture

CLOUD_RES_M = 1.0  # grid of the per-frame cloud-shadow map, metres
_CLOUD_CELL_M = 25.0  # size of cloud shadows, metres
_SKYLINE_BINS = 2048  # azimuth resolution of the skyline profile, from map +x counter-clockwise


@dataclass(frozen=True)
class Skyline:
    """Skyline profile over the full circle of azimuths.

    Attributes:
        tops: (_SKYLINE_BINS,) float32 tan of the top elevation per azimuth bin (< 0: no block).
        block: (_SKYLINE_BINS,) uint8 index of the block each bin belongs to.
        shade: (n_blocks,) float32 brightness factor of each block (n_blocks <= 64).
    """

    tops: np.ndarray
    block: np.ndarray
    shade: np.ndarray


def sample_skyline(rng: np.random.Generator, style: SceneAppearance) -> Skyline:
    """Draw a skyline of 20-60 blocks, about a quarter of them gaps of open sky.

    Bin ``i`` covers azimuths ``[i, i + 1) * 2 pi / _SKYLINE_BINS`` from ``map`` +x.
    """
    cuts = np.sort(rng.uniform(0.0, 1.0, rng.integers(20, 60)))  # <= 60 blocks: uint8 ids
    block = np.searchsorted(cuts, np.linspace(0.0, 1.0, _SKYLINE_BINS, endpoint=False))
    heights = style.skyline_height * rng.uniform(0.2, 1.6, len(cuts) + 1)
    heights[rng.random(len(cuts) + 1) < 0.25] = -1.0
    shade = rng.uniform(0.6, 1.3, len(cuts) + 1)
    return Skyline(heights[block].astype(np.float32), block.astype(np.uint8),
                   shade.astype(np.float32))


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
        (h, W, 3) uint8 RGB.
    """
    # One uint8 palette index per pixel, then one LUT: 0-127 the sky gradient from the horizon
    # up, 128 + k the skyline block k.
    up = np.clip(sine * np.float32(2.5), 0.0, 1.0)
    up *= 2.0 - up  # ease out: the blue deepens quickly above the horizon haze
    index = (up * np.float32(127.0)).astype(np.uint8)
    # cv2.phase is atan2(y, x) in [0, 2 pi), several times faster than numpy's.
    angle = cv2.phase(np.ascontiguousarray(dir_x), np.ascontiguousarray(dir_y))
    bins = (angle * np.float32(_SKYLINE_BINS / (2 * np.pi))).astype(np.int32)
    bins[bins >= _SKYLINE_BINS] = 0
    # Compare sines, not tangents: tan -> sin per bin is cheaper than per pixel.
    top_sine = skyline.tops / np.sqrt(1.0 + skyline.tops ** 2)
    base_sine = np.float32(skyline_base / np.sqrt(1.0 + skyline_base ** 2))
    solid = (sine > base_sine) & (sine < top_sine[bins])
    index[solid] = 128 + skyline.block[bins[solid]]
    palette = np.zeros((256, 3))
    t = np.linspace(0.0, 1.0, 128)[:, None]
    palette[:128] = style.sky_horizon_rgb + t * (style.sky_zenith_rgb - style.sky_horizon_rgb)
    palette[128:128 + len(skyline.shade)] = style.skyline_rgb * skyline.shade[:, None]
    lut = np.clip(np.round(palette), 0, 255).astype(np.uint8)[None]  # (1, 256, 3)
    return cv2.LUT(cv2.cvtColor(index, cv2.COLOR_GRAY2RGB), lut)


def cloud_shadows(texture: GroundTexture, lighting: FrameLighting,
                   seed: int) -> np.ndarray | None:
    """Per-frame drifting cloud shadows over the texture area, or None on a clear frame.

    Returns:
        (rows, cols) uint8 shade factors times 128 on a ``CLOUD_RES_M`` grid with the
        texture's origin.
    """
    if lighting.cloud_shadow <= 0:
        return None
    side_m = texture.image.shape[0] * texture.resolution_m
    side = int(np.ceil(side_m / CLOUD_RES_M)) + 1
    noise = world_noise(texture.origin_xy, (side, side), CLOUD_RES_M, _CLOUD_CELL_M,
                        seed % 2 ** 32 + 101)
    shadow = np.clip((noise - lighting.cloud_cover) * 3.0, 0.0, 1.0)
    return np.round(128.0 * (1.0 - lighting.cloud_shadow * shadow)).astype(np.uint8)
