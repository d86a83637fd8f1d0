"""A "same"-padded convolution and its ReLU6 as one oneDNN primitive, for the CPU inference copy.

:class:`FusedConv2d` wraps a BatchNorm-folded :class:`~insmapper_ros.model.efficientnet.SameConv2d`
of the inference copy (:func:`insmapper_ros.model.mapper.inference_model`) and runs it, with the
ReLU6 that follows it (or none, for the 1x1 project convolutions), as
``torch.ops.mkldnn._convolution_pointwise``: the clamp is a post-op of the convolution instead of
a second pass over its output. Measured with the ``small_lite`` backbone on this CPU, one thread
(docs/model.md "`small_lite`: fused backbone convolutions").

What the fused call does differently from the wrapped convolution, none of which changes the
arithmetic:
    - the weights are cast once to the compute dtype (the autocast dtype, or the input's) and
      packed once into oneDNN's blocked layout (``torch.ops.mkldnn._reorder_convolution_weight``)
      instead of being cast by autocast and reordered by oneDNN on every call; autocast does not
      cover the ``mkldnn`` ops, so the input is cast here as autocast would cast it;
    - an asymmetric "same" padding (the stem and the stride-2 depthwise convolutions of an even
      input size: one row / column more at the bottom / right) is not written out
      (``_zero_pad``, a copy of the input); the convolution pads symmetrically by the larger
      amount and the kernel gets as many leading zero rows / columns as the top / left padding
      is smaller, so every output takes the same input pixels with the same weights.

Measured bit-identical to the wrapped convolution in bf16 and within float rounding in fp32 (the
plain fp32 depthwise convolutions take PyTorch's direct kernel, not oneDNN); the bounds are in
tests/model/test_fused_conv.py.

The fused call serves inference only (the rule of the other inference kernels,
:func:`~insmapper_ros.model.deformable_attention.needs_reference_kernel`): when autograd
records, a trace or ONNX export runs, the input is not on the CPU, its compute dtype is neither
float32 nor bfloat16, or this torch has no oneDNN (:func:`onednn_fusion_available`), the wrapped
convolution and ``F.relu6`` run instead.
"""

from __future__ import annotations

from functools import cache

import torch
import torch.nn.functional as F
from torch import nn

from insmapper_ros.model.deformable_attention import needs_reference_kernel
from insmapper_ros.model.efficientnet import SameConv2d

# Activations the fused call can apply: name -> (oneDNN post-op, its scalars).
ACTIVATIONS = {None: ('none', []), 'relu6': ('hardtanh', [0.0, 6.0])}
_FUSED_DTYPES = (torch.float32, torch.bfloat16)


@cache
def onednn_fusion_available() -> bool:
    """Whether this torch runs ``mkldnn._convolution_pointwise`` (a CPU build with oneDNN)."""
    if not torch.backends.mkldnn.is_available():
        return False
    try:
        return all(hasattr(torch.ops.mkldnn, name)
                   for name in ('_convolution_pointwise', '_reorder_convolution_weight'))
    except RuntimeError:  # no mkldnn operator namespace in this build
        return False


class FusedConv2d(nn.Module):
    """``activation(conv(x))`` in one oneDNN call on CPU; ``conv`` itself elsewhere.

    Args:
        conv: a "same"-padded convolution with dilation 1 (BatchNorm folded into it, so it
            usually has a bias).
        activation: ``'relu6'`` or None (the convolution alone).

    Raises:
        ValueError: for an activation not in :data:`ACTIVATIONS` or a dilated convolution.
    """

    def __init__(self, conv: SameConv2d, activation: str | None) -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f'activation = {activation!r} is not one of {list(ACTIVATIONS)}')
        if conv.dilation != (1, 1):
            raise ValueError(f'FusedConv2d needs dilation (1, 1), got {conv.dilation!r}')
        self.conv = conv
        self.activation = activation
        # (dtype, extra top rows, extra left columns) -> (packed weight, bias); the weights'
        # identity and version counters when it was filled (a changed weight empties it)
        self._weights: dict[tuple[torch.dtype, int, int],
                            tuple[torch.Tensor, torch.Tensor | None]] = {}
        self._weights_state: tuple[int, ...] = ()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C_in, H, W) -> (B, C_out, ceil(H / stride), ceil(W / stride)).

        The fused output has the compute dtype (the autocast dtype under autocast, as the
        wrapped convolution's) and oneDNN's choice of memory format (channels-last for a
        channels-last input).
        """
        dtype = (torch.get_autocast_dtype('cpu') if torch.is_autocast_enabled('cpu')
                 else x.dtype)
        if (x.device.type != 'cpu' or dtype not in _FUSED_DTYPES
                or not onednn_fusion_available() or needs_reference_kernel(x)):
            return self._reference(x)
        (top, bottom), (left, right) = self.conv.same_padding(x.shape[-2:])
        padding = [bottom, right]  # symmetric, the larger side (module docstring)
        weight, bias = self._packed(dtype, bottom - top, right - left, padding, x.shape)
        post_op, scalars = ACTIVATIONS[self.activation]
        return torch.ops.mkldnn._convolution_pointwise(
            x.to(dtype), weight, bias, padding, list(self.conv.stride), [1, 1],
            self.conv.groups, post_op, scalars, '')

    def _reference(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv(x)
        return F.relu6(out, inplace=True) if self.activation == 'relu6' else out

    def _packed(self, dtype: torch.dtype, extra_rows: int, extra_columns: int,
                padding: list[int], input_size: torch.Size
                ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The weight (zero-extended at the top / left, cast, packed) and bias for ``dtype``.

        Packed for the first input size seen (oneDNN picks the blocked layout for it); another
        size gives the same result, oneDNN reorders the weight again for it.
        """
        weight, bias = self.conv.weight, self.conv.bias
        state = (*_identity(weight), *(() if bias is None else _identity(bias)))
        if state != self._weights_state:
            self._weights.clear()
            self._weights_state = state
        key = (dtype, extra_rows, extra_columns)
        if key not in self._weights:
            # (O, I / groups, kh + extra_rows, kw + extra_columns), leading zeros
            extended = F.pad(weight.detach(), (extra_columns, 0, extra_rows, 0)).to(dtype)
            packed = torch.ops.mkldnn._reorder_convolution_weight(
                extended.contiguous(memory_format=torch.channels_last), padding,
                list(self.conv.stride), [1, 1], self.conv.groups, list(input_size))
            self._weights[key] = (packed, None if bias is None else bias.detach().to(dtype))
        return self._weights[key]

    def __getstate__(self) -> dict:
        """The module's state without the packed weights, for ``copy.deepcopy`` and pickling.

        Packed weights are opaque oneDNN tensors (no storage to copy or save); a copy packs its
        own on its first call.
        """
        state = self.__dict__.copy()
        state['_weights'] = {}
        state['_weights_state'] = ()
        return state

    def _apply(self, fn, recurse=True):  # nn.Module's signature
        # .to(), .float(), .cuda(), ... may replace the weights' storage in place: repack
        self._weights.clear()
        self._weights_state = ()
        return super()._apply(fn, recurse)


def _identity(tensor: torch.Tensor) -> tuple[int, int]:
    """``(id, version counter)`` of a weight, to notice a replaced or changed one.

    An inference tensor (made under ``torch.inference_mode``) has no version counter: -1, so
    only its replacement is noticed, not an in-place change.
    """
    return id(tensor), -1 if tensor.is_inference() else tensor._version
