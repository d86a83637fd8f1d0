"""Load the mapper the node runs, from a checkpoint or as fresh weights of a preset / config.

The model code (:mod:`insmapper_ros.model.mapper`) is imported lazily so the node's ROS-free
pieces and their tests do not pay for torch. :class:`MapperLike` is the one call the node needs.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from insmapper_ros.map_element import MapElement
from insmapper_ros.node.errors import NodeStartError

_LOG = logging.getLogger(__name__)


class MapperLike(Protocol):
    """What the node calls: one synchronised frame in, map elements in ``base_link`` out."""

    def predict(self, images: list[np.ndarray], intrinsics: list[np.ndarray],
                base_from_optical: list[np.ndarray], score_threshold: float,
                max_elements: int) -> list[MapElement]:
        """Map elements of one frame.

        Args:
            images: N (H, W, 3) uint8 RGB images in model camera order.
            intrinsics: N (3, 3) float64 K in pixels.
            base_from_optical: N (4, 4) float64 ``base_link <- <camera>_optical``.
            score_threshold: elements scoring below it are dropped.
            max_elements: at most this many, highest scores first.
        """
        ...


@dataclass(frozen=True)
class LoadedMapper:
    """A loaded mapper and a one-line description for the log and diagnostics.

    Attributes:
        mapper: the mapper.
        description: e.g. ``checkpoint /path/x.pt`` or ``FRESH WEIGHTS (preset small)``.
        device: the torch device it runs on, e.g. ``cpu``.
        load_s: seconds the load took.
    """

    mapper: MapperLike
    description: str
    device: str
    load_s: float


def _resolve_device(device: str) -> str:
    import torch

    if device == 'auto':
        return 'cuda' if torch.cuda.is_available() else 'cpu'
    if device == 'cuda' and not torch.cuda.is_available():
        raise NodeStartError("model.device is 'cuda' but CUDA is not available")
    return device


def load_mapper(checkpoint: str, preset: str, device: str, precision: str) -> LoadedMapper:
    """Load from ``checkpoint``, the bundled checkpoint, or fresh weights of ``preset``.

    Args:
        checkpoint: path, or '' for the bundled checkpoint (fresh weights when none is bundled).
        preset: preset name or model config YAML path, used for fresh weights only.
        device: ``auto``, ``cpu`` or ``cuda``.
        precision: ``fp32``, ``fp16`` or ``bf16``.

    Raises:
        NodeStartError: with one clear line naming what failed (the cause is chained).
    """
    start = time.monotonic()
    try:
        from insmapper_ros.model import mapper as mapper_module
        from insmapper_ros.model.config import load_config
        from insmapper_ros.model.config import preset as preset_config

        resolved = _resolve_device(device)
        path = checkpoint or mapper_module.bundled_checkpoint()
        if path:
            if not Path(path).is_file():
                raise NodeStartError(f'model.checkpoint {str(path)!r} does not exist')
            mapper = mapper_module.Mapper.from_checkpoint(path, resolved, precision)
            description = f'checkpoint {path}'
        else:
            is_file = preset.endswith(('.yaml', '.yml'))
            config = load_config(preset) if is_file else preset_config(preset)
            mapper = mapper_module.Mapper.from_config(config, device=resolved,
                                                      precision=precision)
            description = (f'FRESH WEIGHTS ({"config " if is_file else "preset "}{preset}): no '
                           'checkpoint given or bundled, outputs are not meaningful')
    except NodeStartError:
        raise
    except Exception as err:  # noqa: BLE001 - any load failure stops the node with one line
        raise NodeStartError(f'cannot load the model ({type(err).__name__}: {err})') from err
    return LoadedMapper(mapper, description, resolved, time.monotonic() - start)
