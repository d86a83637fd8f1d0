"""Training-only image augmentation: photometric distortion and GridMask (MapTR's pipeline).

Both draw from an explicit ``numpy.random.Generator``, so a sample's augmentation is a function
of the seed the trainer derives for it (and resuming reproduces it exactly).

- :func:`photometric_distortion`: mmdet3d ``PhotoMetricDistortionMultiViewImage`` with its
  defaults, drawn independently per camera: brightness delta 32 (p 0.5), contrast 0.5-1.5
  (p 0.5, before or after the HSV step at random), saturation 0.5-1.5 (p 0.5), hue delta 18
  degrees (p 0.5), random channel permutation (p 0.5). Deviation: we work on RGB (mmdet3d on
  BGR, which only relabels the permutation) and clip the result back to uint8.
- :func:`grid_mask`: MapTR's ``GridMask(use_h=True, use_w=True, rotate=1, offset=False,
  ratio=0.5, mode=1, prob=0.7)``, applied to the normalised batch, one mask shared by all
  images of the batch as upstream.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch

BRIGHTNESS_DELTA = 32.0
CONTRAST_RANGE = (0.5, 1.5)
SATURATION_RANGE = (0.5, 1.5)
HUE_DELTA = 18.0


def photometric_distortion(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Distort one (H, W, 3) uint8 RGB image; returns a new uint8 array of the same shape."""
    img = image.astype(np.float32)
    if rng.integers(2):
        img += rng.uniform(-BRIGHTNESS_DELTA, BRIGHTNESS_DELTA)
    contrast_first = bool(rng.integers(2))
    if contrast_first and rng.integers(2):
        img *= rng.uniform(*CONTRAST_RANGE)
    # OpenCV float HSV: H in [0, 360), S in [0, 1], V = max channel.
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    if rng.integers(2):
        hsv[..., 1] *= rng.uniform(*SATURATION_RANGE)
    if rng.integers(2):
        hsv[..., 0] = np.mod(hsv[..., 0] + rng.uniform(-HUE_DELTA, HUE_DELTA), 360.0)
    img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    if not contrast_first and rng.integers(2):
        img *= rng.uniform(*CONTRAST_RANGE)
    if rng.integers(2):
        img = img[..., rng.permutation(3)]
    return np.clip(img, 0.0, 255.0).round().astype(np.uint8)


def grid_mask(images: torch.Tensor, rng: np.random.Generator, ratio: float = 0.5,
              prob: float = 0.7) -> torch.Tensor:
    """MapTR GridMask on a normalised batch (B, N, 3, H, W); returns a masked copy.

    With probability ``prob`` a grid of square holes of period ``d`` (random in [2, min(H, W)))
    and kept band width ``l = d * ratio`` is drawn; ``mode=1`` keeps the bands and zeroes the
    rest (upstream's ``mask = 1 - mask``).
    """
    if rng.random() > prob:
        return images
    height, width = images.shape[-2:]
    side = math.ceil(math.sqrt(height * height + width * width))
    d = int(rng.integers(2, max(3, min(height, width))))
    band = min(max(int(d * ratio + 0.5), 1), d - 1)
    mask = np.ones((side, side), dtype=np.float32)
    start_h, start_w = int(rng.integers(d)), int(rng.integers(d))
    for i in range(side // d):
        s = d * i + start_h
        mask[s:min(s + band, side), :] = 0.0
        s = d * i + start_w
        mask[:, s:min(s + band, side)] = 0.0
    top, left = (side - height) // 2, (side - width) // 2
    mask = 1.0 - mask[top:top + height, left:left + width]
    return images * torch.from_numpy(mask).to(images.device, images.dtype)
