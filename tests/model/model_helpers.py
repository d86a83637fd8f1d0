"""Tiny configs and a synthetic ring rig shared by the model tests."""

from __future__ import annotations

import numpy as np

from insmapper_ros.model.config import (
    BackboneConfig,
    DecoderConfig,
    InputConfig,
    ModelConfig,
    QueryConfig,
    ViewTransformConfig,
)

# optical (z forward, x right, y down) -> base_link (x forward, y left, z up)
BASE_FROM_OPTICAL_ROT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def tiny_config(num_cameras: int = 6, **query_or_decoder: str | float) -> ModelConfig:
    """A model small enough for unit tests (about a second to build and run)."""
    queries = {k: v for k, v in query_or_decoder.items() if k in ('scheme', 'fusion')}
    decoder = {k: v for k, v in query_or_decoder.items() if k not in queries}
    return ModelConfig(
        preset='tiny_test', embed_dims=32, ffn_dims=64,
        input=InputConfig(num_cameras=num_cameras, height=64, width=96),
        backbone=BackboneConfig(depth=18),
        view_transform=ViewTransformConfig(bev_x=8, bev_y=4, self_attn_heads=4),
        queries=QueryConfig(num_instances=3, num_points=4, fusion_ffn_hidden=32, **queries),
        decoder=DecoderConfig(num_layers=2, num_heads=4, **decoder),
    )


def ring_rig(num_cameras: int, width: int = 160, height: int = 90,
             focal: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3, 3) intrinsics and (N, 4, 4) base_link <- optical of cameras looking outwards."""
    ks, ts = [], []
    for i in range(num_cameras):
        yaw = 2.0 * np.pi * i / num_cameras
        c, s = np.cos(yaw), np.sin(yaw)
        yaw_rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        t = np.eye(4)
        t[:3, :3] = yaw_rot @ BASE_FROM_OPTICAL_ROT
        t[:3, 3] = [1.0 * c, 1.0 * s, 1.6]
        ks.append(np.array([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]]))
        ts.append(t)
    return np.stack(ks), np.stack(ts)


def random_images(num_cameras: int, width: int = 160, height: int = 90,
                  seed: int = 0) -> list[np.ndarray]:
    """RGB uint8 noise images."""
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for _ in range(num_cameras)]
