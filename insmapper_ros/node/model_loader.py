"""Load the predictor the node runs, from a checkpoint or as fresh weights of a preset / config.

The model code (:mod:`insmapper_ros.model.mapper`) is imported lazily so the node's ROS-free
pieces and their tests do not pay for torch. :class:`PredictorLike` is the one call the node
needs.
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


class PredictorLike(Protocol):
    """What the node calls: one synchronised frame in, map elements in ``base_link`` out.

    A :class:`~insmapper_ros.model.mapper.MapPredictor` also has ``config`` (its ``bev_frame``,
    ``num_classes`` and ``input``), a settable ``base_from_bev`` and ``uses_can_bus``; the node
    uses them when present (then ``predict`` also takes ``can_bus=``) and treats a predictor
    without them as one that predicts the four classes in base_link with no can_bus input, from
    full-size images (no reduced JPEG decoding without ``config.input``).
    """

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
class LoadedPredictor:
    """A loaded predictor and a one-line description for the log and diagnostics.

    Attributes:
        predictor: the predictor.
        description: e.g. ``checkpoint /path/x.pt`` or ``FRESH WEIGHTS (preset small)``.
        device: the torch device it runs on, e.g. ``cpu``.
        load_s: seconds the load took.
        fresh: True for random weights (no checkpoint): outputs are not meaningful.
    """

    predictor: PredictorLike
    description: str
    device: str
    load_s: float
    fresh: bool = False


def bundled_checkpoint(preset: str) -> Path | None:
    """The checkpoint shipped in ``insmapper_ros/checkpoints/`` for ``preset``, or None.

    Only ``insmapper_<preset>.safetensors`` counts (``insmapper_small_lite.safetensors`` for
    ``small_lite``, not for ``small``), so a config for another rig never picks up a checkpoint
    it cannot load. A preset given as a YAML path matches by its file stem.
    """
    folder = Path(__file__).resolve().parents[1] / 'checkpoints'
    files = sorted(folder.glob('*.safetensors')) if folder.is_dir() else []
    name = Path(preset).stem if preset.endswith(('.yaml', '.yml')) else preset
    matching = [f for f in files if f.name == f'insmapper_{name}.safetensors']
    return (matching or [None])[0]


def _check_finite(model: object, path: Path) -> None:
    """Refuse a network with NaN or infinite weights: it would fail on every set.

    Raises:
        NodeStartError: naming the checkpoint, how many tensors are bad and the first of them.
    """
    import torch

    tensors = [*model.named_parameters(), *model.named_buffers()]  # type: ignore[attr-defined]
    bad = [name for name, tensor in tensors
           if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all())]
    if bad:
        raise NodeStartError(f'checkpoint {str(path)!r} has non-finite (NaN or Inf) weights in '
                             f'{len(bad)} of {len(tensors)} tensors (first: {bad[0]}); '
                             'refusing to run it')


def load_predictor(checkpoint: str, preset: str, device: str, precision: str,
                   threads: int = 0) -> LoadedPredictor:
    """Load from ``checkpoint``, the bundled checkpoint, or fresh weights of ``preset``.

    Args:
        checkpoint: path, or '' for the bundled checkpoint (fresh weights when none is bundled).
        preset: preset name or model config YAML path, used for fresh weights only.
        device: ``auto``, ``cpu`` or ``cuda``.
        precision: ``fp32``, ``fp16`` or ``bf16``.
        threads: ``torch.set_num_threads`` for inference; 0 keeps torch's default.

    Raises:
        NodeStartError: with one clear line naming what failed (the cause is chained),
            including a checkpoint with NaN or infinite weights.
    """
    start = time.monotonic()
    try:
        from insmapper_ros.model.config import load_config
        from insmapper_ros.model.config import preset as preset_config
        from insmapper_ros.model.mapper import MapPredictor

        if threads > 0:
            import torch

            torch.set_num_threads(threads)
        path = Path(checkpoint) if checkpoint else bundled_checkpoint(preset)
        if path is not None:
            if not path.is_file():
                raise NodeStartError(f'model.checkpoint {str(path)!r} does not exist')
            predictor = MapPredictor.from_checkpoint(path, device, precision)
            _check_finite(predictor.model, path)
            description = f'checkpoint {path}'
        else:
            is_file = preset.endswith(('.yaml', '.yml'))
            config = load_config(preset) if is_file else preset_config(preset)
            predictor = MapPredictor.from_config(config, device=device, precision=precision)
            description = (f'FRESH WEIGHTS ({"config " if is_file else "preset "}{preset}): no '
                           'checkpoint given or bundled, outputs are not meaningful')
    except NodeStartError:
        raise
    except Exception as err:  # noqa: BLE001 - any load failure stops the node with one line
        raise NodeStartError(f'cannot load the model ({type(err).__name__}: {err})') from err
    description += f' [precision {predictor.precision}]'  # the resolved one ('auto' -> bf16/fp32)
    return LoadedPredictor(predictor, description, str(predictor.device), time.monotonic() - start,
                           fresh=path is None)
