"""Random appearance of synthetic frames: what a scene looks like and how one frame is lit.

Two levels of randomness, both drawn from a seeded :class:`numpy.random.Generator`:

- :class:`SceneAppearance` stays fixed along a drive (asphalt shade, verge type, paint wear, kerb
  and sidewalk widths, crossing stripe spacing), so consecutive frames of one scene agree the way
  real video does.
- :class:`FrameLighting` changes every frame (sun gain, colour tint, gamma, blur, sensor noise,
  per-camera auto-exposure, drifting cloud shadows on the ground), so a model cannot memorise
  pixels.

Colours are RGB floats in [0, 255]. Ranges are hand-tuned to look like daytime street imagery
(dark to light grey asphalt, grass or dirt verges, concrete sidewalks, worn white / yellow
paint); they are not fitted to any dataset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Verge materials outside the road and sidewalk: grass, dry grass, dirt, gravel.
_VERGE_COLOURS = np.array([
    [74.0, 98.0, 52.0], [122.0, 118.0, 72.0], [112.0, 94.0, 74.0], [128.0, 124.0, 116.0],
])


@dataclass(frozen=True)
class SceneAppearance:
    """Materials of one scene; constant along a drive.

    Attributes:
        asphalt_rgb: (3,) road surface colour.
        asphalt_variation: relative amplitude of world-anchored low-frequency shade noise.
        patch_amount: relative darkening / lightening of repaired-asphalt patches.
        grain: relative amplitude of fine texture grain.
        tyre_tracks: relative darkening (negative: polishing) of the worn wheel paths along
            lane centres.
        kerb_rgb: (3,) kerb stone colour.
        kerb_width_m: kerb edge width outside the drivable area, metres (0 for none).
        sidewalk_rgb: (3,) sidewalk colour.
        sidewalk_width_m: sidewalk width beyond the kerb, metres (0 for none).
        verge_rgb: (3,) colour beyond the sidewalk.
        white_rgb: (3,) white paint colour.
        yellow_rgb: (3,) yellow paint colour.
        paint_width_m: lane paint stroke width, metres (real markings are 0.10-0.20 m).
        paint_wear: 0 (fresh) to 1 (heavily worn) paint.
        double_gap_m: clear gap between the two strokes of a double line, metres.
        zebra_bar_m: crossing stripe width, metres.
        zebra_gap_m: gap between crossing stripes, metres.
        crossing_lines: share of crossings drawn as two transverse lines instead of a zebra.
        shadow_strength: fraction of light blocked inside shadow patches (0 = no shadows).
        shadow_coverage: rough fraction of the ground in shadow.
        sky_zenith_rgb: (3,) sky colour overhead.
        sky_horizon_rgb: (3,) sky colour at the horizon, also the distance haze.
        skyline_rgb: (3,) colour of the distant building / tree silhouettes.
        skyline_height: typical elevation (tan of angle) of the silhouettes above the horizon.
    """

    asphalt_rgb: np.ndarray
    asphalt_variation: float
    patch_amount: float
    grain: float
    tyre_tracks: float
    kerb_rgb: np.ndarray
    kerb_width_m: float
    sidewalk_rgb: np.ndarray
    sidewalk_width_m: float
    verge_rgb: np.ndarray
    white_rgb: np.ndarray
    yellow_rgb: np.ndarray
    paint_width_m: float
    paint_wear: float
    double_gap_m: float
    zebra_bar_m: float
    zebra_gap_m: float
    crossing_lines: float
    shadow_strength: float
    shadow_coverage: float
    sky_zenith_rgb: np.ndarray
    sky_horizon_rgb: np.ndarray
    skyline_rgb: np.ndarray
    skyline_height: float


@dataclass(frozen=True)
class FrameLighting:
    """Per-frame photometric randomisation, applied in image space.

    Attributes:
        gain: global brightness factor (sun / cloud).
        tint_rgb: (3,) per-channel white-balance factors.
        gamma: tone curve exponent applied to [0, 1] intensities.
        blur_sigma_px: Gaussian blur sigma in pixels at 1600 px image width (scaled with width).
        noise_sigma: sensor noise standard deviation, in 0-255 levels.
        exposure_jitter: relative spread of per-camera auto-exposure around ``gain``.
        cloud_shadow: fraction of light blocked under drifting cloud shadows (0: clear sky).
        cloud_cover: threshold in [-1, 1] of the cloud noise (lower: more of the ground shaded).
    """

    gain: float
    tint_rgb: np.ndarray
    gamma: float
    blur_sigma_px: float
    noise_sigma: float
    exposure_jitter: float
    cloud_shadow: float
    cloud_cover: float


def _jitter(rng: np.random.Generator, rgb: np.ndarray, spread: float) -> np.ndarray:
    """Scale a colour by a common factor and small per-channel factors."""
    common = rng.uniform(1.0 - spread, 1.0 + spread)
    channel = rng.uniform(0.96, 1.04, size=3)
    return np.clip(np.asarray(rgb, dtype=np.float64) * common * channel, 0.0, 255.0)


def sample_scene_appearance(rng: np.random.Generator) -> SceneAppearance:
    """Draw the materials of one scene.

    Args:
        rng: the scene's generator; the same state gives the same appearance.

    Returns:
        A :class:`SceneAppearance`.
    """
    grey = rng.uniform(55.0, 125.0)  # fresh dark asphalt .. old light-grey concrete road
    asphalt = grey * np.array([1.0, 1.0, rng.uniform(1.0, 1.08)])
    sidewalk_grey = rng.uniform(135.0, 185.0)
    has_sidewalk = rng.random() < 0.7
    return SceneAppearance(
        asphalt_rgb=_jitter(rng, asphalt, 0.04),
        asphalt_variation=rng.uniform(0.03, 0.12),
        patch_amount=rng.uniform(0.0, 0.2),
        grain=rng.uniform(0.02, 0.08),
        tyre_tracks=rng.uniform(-0.04, 0.1),
        kerb_rgb=_jitter(rng, np.full(3, rng.uniform(150.0, 200.0)), 0.05),
        kerb_width_m=rng.uniform(0.15, 0.3) if rng.random() < 0.8 else 0.0,  # 0: rural edge
        sidewalk_rgb=_jitter(rng, np.full(3, sidewalk_grey), 0.05),
        sidewalk_width_m=rng.uniform(1.5, 4.0) if has_sidewalk else 0.0,
        verge_rgb=_jitter(rng, _VERGE_COLOURS[rng.integers(len(_VERGE_COLOURS))], 0.12),
        white_rgb=_jitter(rng, np.full(3, rng.uniform(205.0, 245.0)), 0.03),
        yellow_rgb=_jitter(rng, np.array([225.0, rng.uniform(160.0, 195.0), 45.0]), 0.06),
        paint_width_m=rng.uniform(0.11, 0.2),
        paint_wear=rng.uniform(0.0, 0.4),
        double_gap_m=rng.uniform(0.12, 0.25),
        zebra_bar_m=rng.uniform(0.4, 0.6),
        zebra_gap_m=rng.uniform(0.4, 0.8),
        crossing_lines=rng.uniform(0.2, 0.6) if rng.random() < 0.4 else 0.0,
        shadow_strength=rng.uniform(0.0, 0.5) if rng.random() < 0.6 else 0.0,
        shadow_coverage=rng.uniform(0.1, 0.4),
        sky_zenith_rgb=_jitter(rng, np.array([95.0, 140.0, 205.0]), 0.15),
        sky_horizon_rgb=_jitter(rng, np.array([200.0, 210.0, 220.0]), 0.08),
        skyline_rgb=_jitter(rng, np.array([95.0, 100.0, 95.0]), 0.3),
        skyline_height=rng.uniform(0.02, 0.15),
    )


def sample_frame_lighting(rng: np.random.Generator) -> FrameLighting:
    """Draw the photometric randomisation of one frame.

    Args:
        rng: the frame's generator.

    Returns:
        A :class:`FrameLighting`.
    """
    return FrameLighting(
        gain=rng.uniform(0.7, 1.25),
        tint_rgb=rng.uniform(0.92, 1.08, size=3),
        gamma=rng.uniform(0.85, 1.2),
        blur_sigma_px=rng.uniform(0.0, 2.0),
        noise_sigma=rng.uniform(0.5, 4.0),
        exposure_jitter=rng.uniform(0.0, 0.12),
        cloud_shadow=rng.uniform(0.1, 0.35) if rng.random() < 0.4 else 0.0,
        cloud_cover=rng.uniform(-0.3, 0.5),
    )
