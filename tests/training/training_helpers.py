"""Tiny bags and configs shared by the training and evaluation-CLI tests."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from insmapper_ros.model.config import (
    BackboneConfig,
    DecoderConfig,
    InputConfig,
    ModelConfig,
    QueryConfig,
    ViewTransformConfig,
)
from insmapper_ros.training.config import TrainConfig

TINY_WIDTH, TINY_HEIGHT = 160, 90  # rendered image size of the test bags


def tiny_model_config() -> ModelConfig:
    """A model that trains a step in well under a second on one core."""
    return ModelConfig(
        preset='tiny_test', embed_dims=32, ffn_dims=64, dropout=0.1,
        input=InputConfig(height=48, width=80),
        backbone=BackboneConfig(depth=18),
        view_transform=ViewTransformConfig(bev_x=12, bev_y=6, self_attn_heads=4),
        queries=QueryConfig(num_instances=12, num_points=6, fusion_ffn_hidden=32),
        decoder=DecoderConfig(num_layers=2, num_heads=4))


def tiny_train_config(**changes) -> TrainConfig:
    """Few steps, no warm-up surprises, frequent logs."""
    base = TrainConfig(max_steps=6, batch_size=1, warmup_steps=2, checkpoint_every=3,
                       log_every=1, keep_checkpoints=0, precision='fp32')
    return base.replace(**changes)


def make_bags(root: Path, seeds: str = '0:1', poses: int = 3) -> list[Path]:
    """Render procedural worlds into ``root`` (skipped when already there); their bag paths."""
    from insmapper_ros.convert.make_worlds import main as make_worlds

    if not root.exists():
        code = make_worlds(['--seeds', seeds, '--poses', str(poses), '--out', str(root),
                            '--width', str(TINY_WIDTH), '--height', str(TINY_HEIGHT),
                            '--quiet'])
        assert code == 0
    return sorted(p.parent for p in root.glob('*/metadata.yaml'))


def ddp_worker(rank: int, world_size: int, port: int, bag: str, out: str) -> None:
    """One rank of the 2-process gloo test: train a few steps, save this rank's weights."""
    os.environ.update(MASTER_ADDR='127.0.0.1', MASTER_PORT=str(port), RANK=str(rank),
                      WORLD_SIZE=str(world_size), LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    from insmapper_ros.training.dataset import BagDataset
    from insmapper_ros.training.distributed import cleanup, init_distributed, unwrap
    from insmapper_ros.training.trainer import Trainer

    info = init_distributed('cpu')
    try:
        config = tiny_model_config()
        dataset = BagDataset([bag], config)
        trainer = Trainer(config, tiny_train_config(max_steps=3, checkpoint_every=100), dataset,
                          out, None, info, show_progress=False)
        trainer.train()
        torch.save({'state': unwrap(trainer.model).state_dict(),
                    'indices': trainer._batch_indices(0)[1]}, f'{out}/rank{rank}.pt')
    finally:
        cleanup(info)
