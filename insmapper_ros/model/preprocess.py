"""Frame preprocessing shared by :class:`~insmapper_ros.model.mapper.MapPredictor` and the trainer.

One frame = N RGB uint8 images of any size, their 3x3 intrinsics and 4x4 ``base_link <- optical``
extrinsics. Each image is scaled by ``s = min(H / h, W / w)`` (bilinear, as mmcv's ``imrescale``),
ImageNet-normalised and padded with zeros (in normalised space, as MapTR pads after normalising)
at the bottom/right to the network input H x W. The intrinsics scale with the resize
(``fx, cx`` by the width ratio, ``fy, cy`` by the height ratio, MapTR's convention). The projection
``base_link -> input pixels`` is ``[[K', 0], [0, 1]] @ inv(base_from_optical)``.

``input.resize = 'fixed_scale'`` is MapTR's test pipeline instead (``NormalizeMultiviewImage``,
``RandomScaleImageMultiViewImage(scales=[s])``, ``PadMultiViewImage(size_divisor=32)``): the
image is normalised first (float32, ``(x - mean) * (1 / std)`` as mmcv's ``imnormalize``), then
resized bilinearly to ``int(w * s) x int(h * s)`` (mmcv's ``imresize``, cv2 INTER_LINEAR on
float32), then zero-padded bottom/right to multiples of 32; the projection is
``diag(s, s, 1, 1) @ [[K, 0], [0, 1]] @ inv(bev_from_optical)``, i.e. MapTR's ``lidar2img``
scaled by exactly ``s``. All cameras must share one resolution (MapTR normalises every camera's
pixels by camera 0's padded size).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch

from insmapper_ros.errors import CalibrationError, InputError
from insmapper_ros.geometry import invert_transform
from insmapper_ros.model.config import InputConfig
from insmapper_ros.rig import check_extrinsics, check_intrinsics


def validate_frame(images: Sequence[np.ndarray], intrinsics: Sequence[np.ndarray] | np.ndarray,
                   base_from_optical: Sequence[np.ndarray] | np.ndarray,
                   num_cameras: int) -> tuple[np.ndarray, np.ndarray]:
    """Check one frame's inputs; returns (N, 3, 3) K and (N, 4, 4) extrinsics as float64.

    Raises:
        InputError: wrong camera count, or an image that is not an HxWx3 uint8 array (the
            message names the camera index and the offending shape / dtype).
        CalibrationError: non-finite or degenerate intrinsics or extrinsics, naming the camera
            index and the value.
    """
    if len(images) != num_cameras:
        raise InputError(f'got {len(images)} images, the model expects {num_cameras} cameras')
    if len(intrinsics) != num_cameras or len(base_from_optical) != num_cameras:
        raise CalibrationError(f'got {len(intrinsics)} intrinsics and {len(base_from_optical)} '
                               f'extrinsics for {num_cameras} cameras')
    for i, image in enumerate(images):
        if not isinstance(image, np.ndarray):
            raise InputError(f'camera {i}: image must be a numpy array, '
                             f'got {type(image).__name__}')
        if image.dtype != np.uint8:
            raise InputError(f'camera {i}: image dtype must be uint8, got {image.dtype}')
        if image.ndim != 3 or image.shape[2] != 3 or min(image.shape[:2]) < 1:
            raise InputError(f'camera {i}: image must be HxWx3 RGB, got shape {image.shape}')
    ks, extrinsics = [], []
    for i, (k, t) in enumerate(zip(intrinsics, base_from_optical, strict=True)):
        ks.append(check_intrinsics(i, k))
        extrinsics.append(check_extrinsics(i, t))
    return np.stack(ks), np.stack(extrinsics)


def resize_scale(height: int, width: int, input_config: InputConfig) -> float:
    """Scale that fits an ``height x width`` image into the network input."""
    return min(input_config.height / height, input_config.width / width)


def projection_matrices(intrinsics: np.ndarray, base_from_optical: np.ndarray) -> np.ndarray:
    """(N, 3, 3) input-pixel K and (N, 4, 4) base_link <- optical -> (N, 4, 4) projections."""
    out = np.zeros((len(intrinsics), 4, 4))
    for i, (k, t) in enumerate(zip(intrinsics, base_from_optical, strict=True)):
        viewpad = np.eye(4)
        viewpad[:3, :3] = k
        out[i] = viewpad @ invert_transform(t)
    return out


def preprocess_frame(images: Sequence[np.ndarray], intrinsics: Sequence[np.ndarray] | np.ndarray,
                     base_from_optical: Sequence[np.ndarray] | np.ndarray,
                     input_config: InputConfig,
                     channels_last: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Turn one frame into model tensors (validated first, see :func:`validate_frame`).

    Args:
        images: N RGB uint8 (h_i, w_i, 3) arrays, any size.
        intrinsics: N (3, 3) pixel intrinsics of those images.
        base_from_optical: N (4, 4) transforms ``base_link <- optical``.
        input_config: the network input (size, camera count, normalisation).
        channels_last: return the images channels-last in memory (same shape and values, the
            layout the backbone converts to anyway: one copy less; the inference fast path).

    Returns:
        images (N, 3, H, W) float32 normalised and padded, and projections (N, 4, 4) float32
        base_link homogeneous -> input pixels; add the batch dimension to feed the model.
    """
    ks, extrinsics = validate_frame(images, intrinsics, base_from_optical,
                                    input_config.num_cameras)
    if input_config.resize == 'fixed_scale':
        return _fixed_scale(images, ks, extrinsics, input_config)
    height, width = input_config.height, input_config.width
    mean = torch.tensor(input_config.mean, dtype=torch.float32)
    inv_std = torch.from_numpy(1.0 / np.asarray(input_config.std, dtype=np.float32))
    out = torch.zeros(len(images), height, width, 3)  # (N, H, W, 3)
    out_np = out.numpy()  # the same memory
    scaled_k = ks.copy()
    for i, image in enumerate(images):
        h, w = image.shape[:2]
        scale = resize_scale(h, w, input_config)
        new_w = min(width, max(1, round(w * scale)))
        new_h = min(height, max(1, round(h * scale)))
        resized = image if (new_w, new_h) == (w, h) else cv2.resize(
            image, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
        # (h', w', 3) uint8 -> float32, then (x - mean) * inv_std in place in torch: the same
        # float32 values as numpy's mixed-type ufuncs did, 2-2.5x faster on one thread
        out_np[i, :new_h, :new_w] = resized
        out[i, :new_h, :new_w].sub_(mean).mul_(inv_std)
        scaled_k[i, 0] *= new_w / w
        scaled_k[i, 1] *= new_h / h
    projections = projection_matrices(scaled_k, extrinsics).astype(np.float32)
    # (N, H, W, 3) -> (N, 3, H, W): a channels-last view, or a contiguous copy
    tensor = out.permute(0, 3, 1, 2)
    return (tensor if channels_last else tensor.contiguous()), torch.from_numpy(projections)


def fixed_scale_size(height: int, width: int, input_config: InputConfig) -> tuple[int, int, int,
                                                                                   int]:
    """(h', w', H_pad, W_pad) of MapTR's fixed-scale resize and padding for an h x w image."""
    scale, div = input_config.scale, input_config.pad_divisor
    new_h, new_w = int(height * scale), int(width * scale)
    return new_h, new_w, -(-new_h // div) * div, -(-new_w // div) * div


def _fixed_scale(images: Sequence[np.ndarray], ks: np.ndarray, extrinsics: np.ndarray,
                 input_config: InputConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """MapTR's test-time preprocessing (module docstring); inputs already validated."""
    sizes = {image.shape[:2] for image in images}
    if len(sizes) != 1:
        raise InputError(f'input.resize = fixed_scale needs one resolution for all cameras, '
                         f'got {[image.shape[:2] for image in images]}')
    height, width = sizes.pop()
    new_h, new_w, pad_h, pad_w = fixed_scale_size(height, width, input_config)
    if min(new_h, new_w) < 1:
        raise InputError(f'image {height}x{width} scaled by {input_config.scale} is empty')
    mean = np.asarray(input_config.mean, dtype=np.float32)
    inv_std = (1.0 / np.asarray(input_config.std, dtype=np.float64)).astype(np.float32)
    out = np.zeros((len(images), 3, pad_h, pad_w), dtype=np.float32)
    for i, image in enumerate(images):
        normalised = (image.astype(np.float32) - mean) * inv_std  # (h, w, 3)
        resized = normalised if (new_h, new_w) == (height, width) else cv2.resize(
            normalised, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
        out[i, :, :new_h, :new_w] = resized.transpose(2, 0, 1)
    scale = np.diag([input_config.scale, input_config.scale, 1.0, 1.0])
    projections = scale @ projection_matrices(ks, extrinsics)  # (4, 4) @ (N, 4, 4)
    return torch.from_numpy(out), torch.from_numpy(projections.astype(np.float32))
