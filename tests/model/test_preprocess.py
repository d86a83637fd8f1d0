"""preprocess_frame's normalisation: the exact float32 values, for any uint8 array layout."""

import dataclasses

import numpy as np
import torch
from model_helpers import ring_rig, tiny_config

from insmapper_ros.model.preprocess import preprocess_frame


def test_normalisation_is_exact_for_read_only_and_flipped_images():
    # images at the input size are not resized: the input array itself is normalised, here a
    # read-only buffer view and a horizontally flipped (negative-stride) view
    config = tiny_config()
    config = dataclasses.replace(config.input, mean=(123.675, 116.28, 103.53),
                                 std=(58.395, 57.12, 57.375))
    height, width = config.height, config.width
    rng = np.random.default_rng(0)
    raw = rng.integers(0, 256, (6, height, width, 3), dtype=np.uint8)
    read_only = np.frombuffer(raw.tobytes(), np.uint8).reshape(raw.shape)
    images = [read_only[0], raw[1][:, ::-1], *raw[2:]]
    ks, ts = ring_rig(6, width=width, height=height)
    for channels_last in (False, True):
        tensor, _ = preprocess_frame(images, ks, ts, config, channels_last=channels_last)
        mean = np.asarray(config.mean, np.float32)
        inv_std = (1.0 / np.asarray(config.std, np.float32)).astype(np.float32)
        for i, image in enumerate(images):
            expected = (image.astype(np.float32) - mean) * inv_std  # (H, W, 3) float32
            np.testing.assert_array_equal(tensor[i].permute(1, 2, 0).numpy(), expected)
        assert tensor.dtype == torch.float32
