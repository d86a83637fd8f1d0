"""``MapPredictor``: the inference entry point used by the ROS node, demos and evaluation.

One frame in (RGB uint8 images of any size, per-camera intrinsics and ``base_link <- optical``
extrinsics), map elements in ``base_link`` out. Preprocessing (resize, pad, normalise, intrinsics
change) happens inside, once; :meth:`MapPredictor.predict_raw` returns the raw :class:`ModelOutput`
and :attr:`MapPredictor.last_timing` splits the time of the last call into preprocessing, model and
decoding.

BEV frame: a model whose ``config.bev_frame`` is not ``base_link`` (MapTR's, in the nuScenes
LIDAR_TOP frame) runs in the frame given by :attr:`MapPredictor.base_from_bev` (default: the
virtual nuScenes lidar pose, :mod:`insmapper_ros.model.bev_frame`); cameras are re-expressed in it
before the projection and predictions are converted back, so :meth:`MapPredictor.predict` always
returns ``base_link``. can_bus: models with MapTR's can_bus MLP take an optional (18,) vector per
call (None = zeros), single-frame-zeroed as MapTR does.

Precision: ``fp32`` everywhere; ``bf16`` runs the model under ``torch.autocast`` (CPU or CUDA);
``fp16`` needs CUDA and is refused on CPU with a :class:`ConfigError` (CPU half-precision kernels
are slow or missing). ``auto`` (:func:`resolve_precision`) picks ``bf16`` where the hardware has
fast bf16 (a CPU with AVX512-BF16 or AMX, a CUDA device with bf16 support) and ``fp32``
elsewhere; :attr:`MapPredictor.precision` is the one chosen, and it is logged.

Fast path (``fast=True``, the default; docs/model.md "Fast path"): the predictor runs an inference
copy of the network (:func:`inference_model`) with every BatchNorm folded into the convolution
before it, on CPU the EfficientNet-Lite0 convolutions and their ReLU6 fused into single oneDNN
calls (:func:`fuse_convolutions`, :mod:`insmapper_ros.model.fused_conv`) and the GKT rig cache on
(the projection-derived gather plan is reused while the calibration is unchanged), feeds it
channels-last images and runs it under ``torch.inference_mode``. :attr:`MapPredictor.model`
stays the unmodified network (checkpoints are saved from it). ``fast=False`` is the plain path the
fast one is tested against.
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Sequence
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from insmapper_ros.devices import DEVICES
from insmapper_ros.errors import ConfigError
from insmapper_ros.map_element import MapElement
from insmapper_ros.model.bev_frame import BevFrame
from insmapper_ros.model.checkpoint import load_model
from insmapper_ros.model.config import ModelConfig
from insmapper_ros.model.efficientnet import SameConv2d
from insmapper_ros.model.fused_conv import FusedConv2d, onednn_fusion_available
from insmapper_ros.model.insmapper import InsMapper, build_model
from insmapper_ros.model.maptr_encoder import single_frame_can_bus
from insmapper_ros.model.outputs import ModelOutput
from insmapper_ros.model.postprocess import bev_range_of, postprocess
from insmapper_ros.model.preprocess import preprocess_frame

PRECISIONS = {'fp32': torch.float32, 'fp16': torch.float16, 'bf16': torch.bfloat16}
# The precision names MapPredictor accepts: a dtype of PRECISIONS, or 'auto' (resolve_precision).
PRECISION_CHOICES = ('auto', *PRECISIONS)
# /proc/cpuinfo flags of CPUs whose bf16 matrix kernels beat fp32 (oneDNN uses them).
_BF16_CPU_FLAGS = ('avx512_bf16', 'amx_bf16')

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class Timing:
    """Milliseconds spent in the last call, by stage (``decode_ms`` 0 for ``predict_raw``)."""

    preprocess_ms: float
    model_ms: float
    decode_ms: float


def resolve_device(device: str) -> torch.device:
    """``auto`` / ``cpu`` / ``cuda`` (or ``cuda:<i>``) -> a torch device.

    Raises:
        ConfigError: for an unknown name, or ``cuda`` without a CUDA device.
    """
    base = device.split(':', 1)[0]
    if base not in DEVICES or (base != 'cuda' and ':' in device):
        raise ConfigError(f'device = {device!r} is not one of {list(DEVICES)}')
    if base == 'auto':
        return torch.device('cuda' if torch.cuda.is_available() else 'cpu')
    if base == 'cuda' and not torch.cuda.is_available():
        raise ConfigError(f'device = {device!r} but CUDA is not available')
    return torch.device(device)


def cpu_has_fast_bf16() -> bool:
    """Whether this CPU has bf16 dot-product instructions (AVX512-BF16 or AMX).

    Asks torch (``torch.cpu._is_avx512_bf16_supported`` / ``_is_amx_tile_supported``) where it
    can, else reads the flags in ``/proc/cpuinfo``; False when neither answers.
    """
    probes = [getattr(torch.cpu, name, None)
              for name in ('_is_avx512_bf16_supported', '_is_amx_tile_supported')]
    if all(callable(probe) for probe in probes):
        return any(probe() for probe in probes)
    try:
        flags = Path('/proc/cpuinfo').read_text().split()
    except OSError:
        return False
    return any(flag in flags for flag in _BF16_CPU_FLAGS)


def resolve_precision(precision: str, device: torch.device) -> str:
    """``auto`` -> ``bf16`` where bf16 is fast on ``device``, else ``fp32``; others unchanged.

    Raises:
        ConfigError: for a name not in :data:`PRECISION_CHOICES`.
    """
    if precision not in PRECISION_CHOICES:
        raise ConfigError(f'precision = {precision!r} is not one of {list(PRECISION_CHOICES)}')
    if precision != 'auto':
        return precision
    if device.type == 'cuda':
        return 'bf16' if torch.cuda.is_bf16_supported() else 'fp32'
    return 'bf16' if device.type == 'cpu' and cpu_has_fast_bf16() else 'fp32'


# Module class name -> (convolution, folded BatchNorm, activation or None) attribute triples
# whose forward is activation(bn(conv(x))): fused into one FusedConv2d once bn is folded.
_CONV_ACTIVATION_TRIPLES: dict[str, tuple[tuple[str, str, str | None], ...]] = {
    'EfficientNetLite0': (('_conv_stem', '_bn0', '_relu0'),),
    'MBConvBlock': (('_expand_conv', '_bn0', '_relu0'), ('_depthwise_conv', '_bn1', '_relu1'),
                    ('_project_conv', '_bn2', None)),
}


# Module class name -> (convolution, BatchNorm) attribute pairs whose forward is bn(conv(x)).
_CONV_BN_PAIRS: dict[str, tuple[tuple[str, str], ...]] = {
    'ResNet': (('conv1', 'bn1'),),
    'BasicBlock': (('conv1', 'bn1'), ('conv2', 'bn2')),
    'Bottleneck': (('conv1', 'bn1'), ('conv2', 'bn2'), ('conv3', 'bn3')),
    **{name: tuple((conv, bn) for conv, bn, _ in triples)
       for name, triples in _CONV_ACTIVATION_TRIPLES.items()},
}


def fold_batch_norms(module: nn.Module) -> int:
    """Fold every eval-mode BatchNorm that directly follows a convolution into it, in place.

    Handles the ResNet and EfficientNet-Lite0 backbones (:data:`_CONV_BN_PAIRS`, and the
    ``Sequential(conv, bn)`` downsample branches); a folded BatchNorm becomes ``nn.Identity``.
    Any other BatchNorm is left as it is (still correct, just not folded).

    Returns:
        the number of BatchNorm layers folded.
    """
    folded = 0
    for parent in list(module.modules()):
        pairs = _CONV_BN_PAIRS.get(type(parent).__name__, ())
        if isinstance(parent, nn.Sequential):  # e.g. a ResNet downsample: conv, bn
            pairs = tuple((str(i), str(i + 1)) for i in range(len(parent) - 1))
        for conv_name, bn_name in pairs:
            conv, bn = getattr(parent, conv_name, None), getattr(parent, bn_name, None)
            if (not isinstance(conv, nn.Conv2d) or not isinstance(bn, nn.BatchNorm2d)
                    or bn.training or not bn.track_running_stats):
                continue
            setattr(parent, conv_name, fuse_conv_bn_eval(conv, bn))
            setattr(parent, bn_name, nn.Identity())
            folded += 1
    return folded


def fuse_convolutions(module: nn.Module) -> int:
    """Replace each folded EfficientNet-Lite0 convolution and its ReLU6 by a FusedConv2d.

    In place, after :func:`fold_batch_norms`: a convolution whose BatchNorm was folded
    (``nn.Identity``) becomes a :class:`~insmapper_ros.model.fused_conv.FusedConv2d` with the
    ReLU6 that followed it (the ReLU6 becomes ``nn.Identity``), or with none for the 1x1 project
    convolutions. Nothing is replaced when this torch has no oneDNN
    (:func:`~insmapper_ros.model.fused_conv.onednn_fusion_available`) or a convolution's weight
    is not on the CPU; a FusedConv2d itself runs the wrapped convolution under autograd,
    tracing and export.

    Returns:
        the number of convolutions replaced.
    """
    if not onednn_fusion_available():
        return 0
    fused = 0
    for parent in list(module.modules()):
        for conv_name, bn_name, act_name in _CONV_ACTIVATION_TRIPLES.get(type(parent).__name__,
                                                                         ()):
            conv = getattr(parent, conv_name, None)
            act = None if act_name is None else getattr(parent, act_name, None)
            if (not isinstance(conv, SameConv2d) or conv.weight.device.type != 'cpu'
                    or conv.dilation != (1, 1)
                    or not isinstance(getattr(parent, bn_name, None), nn.Identity)
                    or (act_name is not None and not isinstance(act, nn.ReLU6))):
                continue
            setattr(parent, conv_name, FusedConv2d(conv, None if act is None else 'relu6'))
            if act is not None:
                setattr(parent, act_name, nn.Identity())
            fused += 1
    return fused


def inference_model(model: InsMapper) -> InsMapper:
    """An eval-mode copy of ``model`` for the fast path.

    BatchNorm folded (:func:`fold_batch_norms`), on CPU the EfficientNet-Lite0 convolutions
    fused with their ReLU6 (:func:`fuse_convolutions`), GKT rig cache on. ``model`` itself is
    not changed. The copy computes the same function up to float rounding
    (tests/model/test_fast_path.py and tests/model/test_fused_conv.py state the tolerances).
    """
    fast = copy.deepcopy(model).eval()
    for param in fast.parameters():
        param.requires_grad_(False)
    with torch.no_grad():
        folded = fold_batch_norms(fast)
    fused = fuse_convolutions(fast)
    left = sum(isinstance(m, nn.BatchNorm2d) for m in fast.modules())
    _LOG.debug('fast path: %d BatchNorm layers folded, %d left; %d convolutions fused', folded,
               left, fused)
    fast.view_transform.rig_cache = True
    return fast


class MapPredictor:
    """A ready-to-run model on a device at a precision; build with a ``from_*`` constructor.

    Args:
        model: the network (moved to ``device`` and put in eval mode).
        device: ``auto``, ``cpu`` or ``cuda``.
        precision: ``auto`` (:func:`resolve_precision`), ``fp32``, ``fp16`` (CUDA only) or
            ``bf16``.
        fast: run the fast-path copy of the network (module docstring); False runs ``model``
            itself, the plain path.

    Raises:
        ConfigError: for an unknown device or precision, or fp16 without CUDA.
    """

    def __init__(self, model: InsMapper, device: str = 'auto', precision: str = 'fp32',
                 fast: bool = True) -> None:
        if precision not in PRECISION_CHOICES:
            raise ConfigError(f'precision = {precision!r} is not one of '
                              f'{list(PRECISION_CHOICES)}')
        self._device = resolve_device(device)
        if precision == 'fp16' and self._device.type != 'cuda':
            raise ConfigError("precision = 'fp16' needs a CUDA device; on CPU use 'fp32' or "
                              "'bf16'")
        self._precision = resolve_precision(precision, self._device)
        if precision == 'auto':
            _LOG.info('precision auto -> %s on %s', self._precision, self._device)
        self._model = model.to(self._device).eval()
        self._fast = fast
        self._runner = inference_model(self._model) if fast else self._model
        self.last_timing = Timing(0.0, 0.0, 0.0)
        self._bev = BevFrame.default(model.config.bev_frame)

    @property
    def base_from_bev(self) -> np.ndarray:
        """(4, 4) ``base_link <- bev``, the frame the model's BEV is centred in."""
        return self._bev.base_from_bev

    @base_from_bev.setter
    def base_from_bev(self, value: np.ndarray) -> None:
        bev = BevFrame.from_pose(value)
        if self.config.bev_frame == 'base_link' and not bev.is_base_link:
            raise ConfigError('this model predicts in base_link; its BEV frame cannot move')
        self._bev = bev

    @property
    def uses_can_bus(self) -> bool:
        """Whether the model has MapTR's can_bus MLP (then :meth:`predict` takes ``can_bus``)."""
        return self.config.view_transform.can_bus

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = 'auto', precision: str = 'fp32',
                        expected_preset: str | None = None, fast: bool = True) -> MapPredictor:
        """Load a checkpoint (see :func:`insmapper_ros.model.checkpoint.load_model`)."""
        return cls(load_model(path, expected_preset), device, precision, fast)

    @classmethod
    def from_config(cls, config: ModelConfig, device: str = 'auto', precision: str = 'fp32',
                    seed: int | None = 0, fast: bool = True) -> MapPredictor:
        """A model with fresh (random, seeded) weights, for tests, demos and benchmarks."""
        if seed is not None:
            torch.manual_seed(seed)
        return cls(build_model(config), device, precision, fast)

    @property
    def config(self) -> ModelConfig:
        """The model config."""
        return self._model.config

    @property
    def device(self) -> torch.device:
        """The device the model runs on."""
        return self._device

    @property
    def precision(self) -> str:
        """``fp32``, ``fp16`` or ``bf16``: the one in use (``auto`` resolved)."""
        return self._precision

    @property
    def fast(self) -> bool:
        """Whether the fast-path copy of the network runs (class docstring)."""
        return self._fast

    @property
    def model(self) -> InsMapper:
        """The underlying network (eval mode)."""
        return self._model

    @property
    def runner(self) -> InsMapper:
        """The network that runs: the fast path's inference copy, else :attr:`model`."""
        return self._runner

    def _autocast(self) -> AbstractContextManager:
        if self._precision == 'fp32':
            return nullcontext()
        return torch.autocast(self._device.type, dtype=PRECISIONS[self._precision])

    def _sync(self) -> None:
        if self._device.type == 'cuda':
            torch.cuda.synchronize(self._device)

    def predict_raw(self, images: Sequence[np.ndarray],
                    intrinsics: Sequence[np.ndarray] | np.ndarray,
                    base_from_optical: Sequence[np.ndarray] | np.ndarray,
                    can_bus: np.ndarray | None = None) -> ModelOutput:
        """Run the network on one frame; returns the raw output (batch of 1, float32, CPU).

        Points are normalised over ``config.bev_range_m`` in the BEV frame (base_link for our
        presets, :attr:`base_from_bev` for MapTR's).

        Args:
            images: N RGB uint8 (h, w, 3) arrays, any size, in the model's camera order.
            intrinsics: N (3, 3) pixel intrinsics of those images.
            base_from_optical: N (4, 4) ``base_link <- optical`` transforms.
            can_bus: (18,) MapTR can_bus vector (nuScenes layout, see
                :mod:`insmapper_ros.model.maptr_encoder`) for models with the can_bus MLP;
                None = zeros; ignored by other models.

        Raises:
            InputError: wrong camera count, image dtype or shape (naming the camera index).
            CalibrationError: invalid intrinsics or extrinsics (naming the camera index).
        """
        start = time.perf_counter()
        image_tensor, projections = preprocess_frame(images, intrinsics,
                                                     self._bev.cameras_to_bev(base_from_optical),
                                                     self.config.input,
                                                     channels_last=self._fast)
        image_tensor = image_tensor[None].to(self._device, non_blocking=True)
        projections = projections[None].to(self._device, non_blocking=True)
        bus = None
        if self.uses_can_bus:
            seen = single_frame_can_bus(np.zeros(18) if can_bus is None else can_bus)
            bus = torch.tensor(seen[None], dtype=torch.float32, device=self._device)
        self._sync()
        model_start = time.perf_counter()
        with torch.inference_mode(), self._autocast():
            output = self._runner(image_tensor, projections, bus)
        output = _to_float_cpu(output)
        model_end = time.perf_counter()
        self.last_timing = Timing((model_start - start) * 1e3, (model_end - model_start) * 1e3,
                                  0.0)
        return output

    def predict(self, images: Sequence[np.ndarray], intrinsics: Sequence[np.ndarray] | np.ndarray,
                base_from_optical: Sequence[np.ndarray] | np.ndarray,
                score_threshold: float | None = None,
                max_elements: int | None = None,
                can_bus: np.ndarray | None = None) -> list[MapElement]:
        """Map elements in ``base_link`` for one frame, sorted by descending score.

        Args:
            images: N RGB uint8 (h, w, 3) arrays, any size, in the model's camera order.
            intrinsics: N (3, 3) pixel intrinsics of those images.
            base_from_optical: N (4, 4) ``base_link <- optical`` transforms.
            score_threshold: keep elements scoring at least this; None keeps the whole top-k.
            max_elements: top-k size (default 50).
            can_bus: (18,) can_bus vector for models with the can_bus MLP (see
                :meth:`predict_raw`).

        Raises:
            InputError: invalid images, camera count, threshold or ``max_elements``.
            CalibrationError: invalid intrinsics or extrinsics.
        """
        output = self.predict_raw(images, intrinsics, base_from_optical, can_bus)
        start = time.perf_counter()
        elements = self._bev.elements_to_base(postprocess(
            output, bev_range_of(self.config.bev_range_m), score_threshold, max_elements)[0])
        self.last_timing = Timing(self.last_timing.preprocess_ms, self.last_timing.model_ms,
                                  (time.perf_counter() - start) * 1e3)
        return elements


def _to_float_cpu(output: ModelOutput) -> ModelOutput:
    return output.map(lambda t: t.float().cpu())
