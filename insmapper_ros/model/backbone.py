"""Image backbones: ResNet (C5 or C4 output) and the config switch :func:`build_backbone`.

:func:`build_backbone` picks ResNet or EfficientNet-Lite0 (:mod:`.efficientnet`) from the config.

Written here because torchvision is not a dependency; parameter and buffer names equal
``torchvision.models.resnet`` (``conv1``, ``bn1``, ``layer1.0.conv1``, ``layer1.0.downsample.0``
...) so ImageNet weights load with :func:`load_torchvision_weights`. The ``fc`` classifier is
left out. Paper setting (docs/spec/model.md section 2): stage 1 and the stem frozen, every
BatchNorm in eval mode (statistics and affine parameters fixed) also while the model trains.
"""

from __future__ import annotations

import torch
from torch import nn

from insmapper_ros.errors import ConfigError
from insmapper_ros.model.config import BackboneConfig
from insmapper_ros.model.efficientnet import EfficientNetLite0, load_imagenet_weights
from insmapper_ros.model.freezing import FreezableBackbone
from insmapper_ros.model.state_dict import check_state_dict


class BasicBlock(nn.Module):
    """Two 3x3 convolutions (ResNet-18/34)."""

    expansion = 1

    def __init__(self, in_channels: int, channels: int, stride: int = 1,
                 downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, channels, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C_in, H, W) -> (B, C, H / stride, W / stride)."""
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    """1x1 - 3x3 (strided, torchvision "ResNet v1.5") - 1x1 bottleneck (ResNet-50/101)."""

    expansion = 4

    def __init__(self, in_channels: int, channels: int, stride: int = 1,
                 downsample: nn.Module | None = None) -> None:
        super().__init__()
        out_channels = channels * self.expansion
        self.conv1 = nn.Conv2d(in_channels, channels, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)
        self.conv3 = nn.Conv2d(channels, out_channels, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C_in, H, W) -> (B, 4 C, H / stride, W / stride)."""
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


_LAYOUTS: dict[int, tuple[type[nn.Module], tuple[int, int, int, int]]] = {
    18: (BasicBlock, (2, 2, 2, 2)),
    34: (BasicBlock, (3, 4, 6, 3)),
    50: (Bottleneck, (3, 4, 6, 3)),
    101: (Bottleneck, (3, 4, 23, 3)),
}


class ResNet(FreezableBackbone):
    """ResNet returning the stride-32 C5 map (or the stride-16 C4 map, without ``layer4``).

    Args:
        depth: 18, 34, 50 or 101.
        out_stride: 32 (C5) or 16 (C4: ``layer4`` is not built).
        frozen_stages: the stem and this many stages get ``requires_grad = False`` and stay in
            eval mode.
        norm_eval: keep all BatchNorm layers in eval mode in :meth:`train`.
    """

    def __init__(self, depth: int, frozen_stages: int = 1, norm_eval: bool = True,
                 out_stride: int = 32) -> None:
        super().__init__()
        block, counts = _LAYOUTS[depth]
        self.out_stride = out_stride
        self.num_stages = 4 if out_stride == 32 else 3
        self.frozen_stages = frozen_stages
        self.norm_eval = norm_eval
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        in_channels = 64
        stages = zip(counts[:self.num_stages], (64, 128, 256, 512)[:self.num_stages], strict=True)
        for index, (count, channels) in enumerate(stages):
            stride = 1 if index == 0 else 2
            blocks = []
            for i in range(count):
                downsample = None
                out_channels = channels * block.expansion
                if i == 0 and (stride != 1 or in_channels != out_channels):
                    downsample = nn.Sequential(
                        nn.Conv2d(in_channels, out_channels, 1, stride, bias=False),
                        nn.BatchNorm2d(out_channels))
                blocks.append(block(in_channels, channels, stride if i == 0 else 1, downsample))
                in_channels = out_channels
            self.add_module(f'layer{index + 1}', nn.Sequential(*blocks))
        self.out_channels = in_channels
        self._freeze()

    def _frozen_modules(self) -> list[nn.Module]:
        if self.frozen_stages < 0:
            return []
        stem = [self.conv1, self.bn1]
        last = min(self.frozen_stages, self.num_stages)
        return stem + [getattr(self, f'layer{i}') for i in range(1, last + 1)]

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) normalised images -> (B, C, H / s, W / s) features (C5 or C4).

        The output is channels-last in memory (same values): the input is converted because the
        oneDNN CPU convolutions and the max-pool run about 1.4x faster that way (measured with
        ResNet-18 at 6 x 192x352, one thread: 714 -> 513 ms; see docs/model.md).
        """
        x = images.contiguous(memory_format=torch.channels_last)
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        for i in range(1, self.num_stages + 1):
            x = getattr(self, f'layer{i}')(x)
        return x


def load_torchvision_weights(resnet: ResNet, state_dict: dict[str, torch.Tensor]) -> None:
    """Load a torchvision ResNet state dict (the ``fc.*`` classifier keys are ignored).

    Raises:
        CheckpointError: naming missing or unexpected keys, or the first shape mismatch.
    """
    state = {k: v for k, v in state_dict.items() if not k.startswith('fc.')}
    check_state_dict(resnet.state_dict(), state, 'ResNet weights')
    resnet.load_state_dict(state)


def build_backbone(config: BackboneConfig) -> ResNet | EfficientNetLite0:
    """The backbone a config names, with ``out_channels`` and ``out_stride`` attributes.

    ImageNet weights are not loaded here (inference takes every weight from the checkpoint);
    the trainer calls :func:`load_pretrained` for ``pretrained`` configs.
    """
    if config.name == 'efficientnet_lite0':
        return EfficientNetLite0(config.out_stride, config.frozen_stages, config.norm_eval)
    return ResNet(config.depth, config.frozen_stages, config.norm_eval, config.out_stride)


def load_pretrained(backbone: nn.Module) -> None:
    """Load ImageNet weights into a backbone built by :func:`build_backbone`.

    Raises:
        ConfigError: for a backbone with no offline ImageNet weights (ResNet), or a missing
            weights package.
    """
    if not isinstance(backbone, EfficientNetLite0):
        raise ConfigError(f'no offline ImageNet weights for {type(backbone).__name__}')
    load_imagenet_weights(backbone)
