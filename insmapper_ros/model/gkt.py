"""GKT view transformer (geometry-guided kernel attention, MapTR's ``GKT`` encoder).

One encoder layer (docs/spec/model.md section 2): learned BEV queries (Y x X x d) plus a learned
positional encoding; a deformable self-attention on the BEV; for each BEV cell its pillar points
(one per configured height, one attention head each) are projected into every camera; around the
projected feature-map cell a fixed kernel (3 x 5) is gathered and combined with learned softmax
weights; per-camera results are summed over the cameras that see the cell and divided by the hit
count; output projection, dropout, residual, post-norm; FFN.

BEV layout used throughout the model: (B, d, Y, X), i.e. rows along base_link y and columns
along base_link x, so that a normalised point (x_norm, y_norm) is directly a ``grid_sample``
location. Cell centres are at ``(i + 0.5) / size``.

Choices where MapTR / the paper leave room **[our choice]**:
- the projected feature cell is ``floor(u / stride), floor(v / stride)`` with the backbone
  stride 32 (the cell that contains the pixel; equal to MapTR's ``u_norm * w`` when the input
  size is a multiple of 32, and still exact when it is not, e.g. 176 rows -> 6 cells); kernel
  positions outside the feature map are clamped to its border (as MapTR clamps);
- a head (pillar height) whose point is behind the camera (depth <= 0.1 m) or outside the padded
  input image contributes zero for that camera; a camera "sees" a cell when any head is valid.

``sampling = 'maptr'`` switches these to MapTR's ``GeometrySptialCrossAttention`` /
``GeometryKernelAttention`` (hustvl/MapTR a6872d8, ``maptr/modules/geometry_kernel_attention.py``
and its CUDA kernel): the tap of kernel offset k is ``round(u_norm * w + k)`` (float32, half to
even) clipped to the map, every head of a camera that sees the cell is sampled (also a head whose
point is behind the camera or outside the image: its coordinates come from the division by
``max(depth, 1e-5)`` and the clip), the depth epsilon is 1e-5, the attention weights come from
the query without the positional encoding (MapTR's ``BEVFormerLayer`` passes none to the
cross-attention), and the 15 taps are ordered x-major (k = 3 (dx + 2) + (dy + 1)) as MapTR's
``grid_offsets``, so that released weights load unchanged. ``can_bus`` and ``level_embed`` add
MapTR's can_bus MLP and level embedding; ``self_attention = 'temporal'`` uses MapTR's
TemporalSelfAttention (:mod:`insmapper_ros.model.maptr_encoder`).

Rig cache (inference): everything the cross-attention derives from the projections alone (the
projected pillar cells, their validity, and per camera the BEV cells it sees, the flat kernel
tap indices and the head mask: :class:`GatherPlan`) is the same for every frame while the
calibration is unchanged. With :attr:`GKTViewTransformer.rig_cache` on (the inference
:class:`~insmapper_ros.model.mapper.MapPredictor` turns it on; training never does) the last rig's
values are kept, keyed on the projection tensor's values, image size and feature-map size; so
are the BEV queries, positional encoding and reference points in the compute dtype (they depend
on the weights only).

Two kernels sum the taps: the per-camera loop (:func:`gkt_gather`, 15 gathers per camera),
used whenever autograd records or the model is traced for ONNX export, and, at inference, one
``embedding_bag`` over :attr:`GatherPlan.bags` (every camera's taps of a cell and head in one
bag, built once per plan, so once per rig with the cache), summed in float32 also under
autocast, with the tap weights' softmax as
:func:`~insmapper_ros.model.deformable_attention.last_axis_softmax`. Tests check that both give
the same output.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import torch
import torch.nn.functional as F
from torch import nn

from insmapper_ros.model.deformable_attention import (
    DeformableAttention,
    last_axis_softmax,
    needs_reference_kernel,
)
from insmapper_ros.model.heads import full_precision
from insmapper_ros.model.maptr_encoder import CanBusMLP, TemporalSelfAttention

_MIN_DEPTH_M = 0.1
MAPTR_MIN_DEPTH = 1e-5


def gkt_gather(value: torch.Tensor, index: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Kernel gather of one camera: for each query and head, a weighted sum of feature cells.

    Args:
        value: (h * w, M, D) per-head image features of one camera, flattened row-major.
        index: (L, M, T) long flat cell indices (row * w + col), T kernel positions.
        weights: (L, M, T) weights.

    Returns:
        (L, M, D).
    """
    heads = torch.arange(value.shape[1], device=value.device)
    out = value.new_zeros(index.shape[0], value.shape[1], value.shape[2])
    # one kernel position at a time keeps memory at (L, M, D) instead of (L, M, T, D)
    for t in range(index.shape[2]):
        out += value[index[:, :, t], heads] * weights[:, :, t, None]
    return out


def project_points(points: torch.Tensor, projections: torch.Tensor,
                   image_size: tuple[int, int],
                   min_depth: float = _MIN_DEPTH_M) -> tuple[torch.Tensor, torch.Tensor]:
    """Project BEV-frame points into every camera.

    Args:
        points: (L, Z, 3) metres in the BEV frame (base_link for our presets).
        projections: (B, N, 4, 4) BEV frame homogeneous -> pixel (u*z, v*z, z, 1) of the input.
        image_size: (H, W) of the padded input.
        min_depth: points need a depth above this; divisions use ``max(depth, min_depth)``
            (0.1 m ours, 1e-5 MapTR's ``point_sampling``).

    Returns:
        uv_norm (B, N, L, Z, 2) pixel / (W, H), and valid (B, N, L, Z) bool (in front, inside).
    """
    homog = torch.cat([points, points.new_ones(points.shape[:-1] + (1,))], -1)
    # (B, N, 1, 1, 4, 4) @ (L, Z, 4, 1) -> (B, N, L, Z, 4): a matmul as MapTR's point_sampling
    cam = torch.matmul(projections.to(points.dtype)[:, :, None, None],
                       homog[..., None]).squeeze(-1)
    depth = cam[..., 2]
    uv = cam[..., :2] / depth.clamp(min=min_depth)[..., None]
    height, width = image_size
    uv_norm = uv / torch.tensor([width, height], dtype=uv.dtype, device=uv.device)
    valid = (depth > min_depth) & (uv_norm > 0).all(-1) & (uv_norm < 1).all(-1)
    return uv_norm, valid


@dataclass(frozen=True)
class CameraTaps:
    """The kernel taps of one camera of one sample (see :class:`GatherPlan`).

    Attributes:
        rows: (L',) long indices of the BEV cells the camera sees.
        index: (L', M, T) long flat feature-map indices (row * w + col) of every tap.
        head_mask: (L', M, 1) float32 1 for heads whose point is valid (ours), None for MapTR's
            sampling (every head of a seen cell counts).
    """

    rows: torch.Tensor
    index: torch.Tensor
    head_mask: torch.Tensor | None


@dataclass(frozen=True)
class GatherPlan:
    """What the GKT cross-attention derives from the rig alone, for one batch.

    Attributes:
        taps: ``taps[b][n]``, the :class:`CameraTaps` of sample b, camera n (None: sees nothing).
        hits: (B, L) float32 number of cameras that see each BEV cell.
        feature_cells: h * w of the feature map the tap indices address.
        heads: M.
        kernel: T, taps per head.
    """

    taps: tuple[tuple[CameraTaps | None, ...], ...]
    hits: torch.Tensor
    feature_cells: int
    heads: int
    kernel: int

    @cached_property
    def bags(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Every tap of every camera as ``embedding_bag`` bags, one per (sample, cell, head).

        A cell's bag holds the T taps of each of the (at most C) cameras that see it, in
        camera order, padded to C cameras with weight 0. Computed once per plan (the rig cache
        keeps the plan while the calibration is unchanged).

        Returns:
            rows (B * L * M, C * T) long rows of the value table flattened as
            (B * N * h * w * M, D), and keep (B, L, M, C, T) float32: the head mask (ours) or 1
            (MapTR's) for real taps, 0 for padding.
        """
        batch, queries = self.hits.shape
        cams = len(self.taps[0])
        slots = max(int(self.hits.max().item()), 1)
        device = self.hits.device
        shape = (batch, queries, slots, self.heads, self.kernel)
        rows = torch.zeros(shape, dtype=torch.long, device=device)
        keep = torch.zeros(shape, dtype=torch.float32, device=device)
        head_ids = torch.arange(self.heads, device=device)[None, :, None]  # (1, M, 1)
        for b, per_camera in enumerate(self.taps):
            used = torch.zeros(queries, dtype=torch.long, device=device)  # slots taken per cell
            for n, taps in enumerate(per_camera):
                if taps is None:
                    continue
                slot = used[taps.rows]
                # table row of (b, n, feature cell, head): ((b N + n) h w + cell) M + m
                rows[b, taps.rows, slot] = ((b * cams + n) * self.feature_cells
                                            + taps.index) * self.heads + head_ids
                keep[b, taps.rows, slot] = 1.0 if taps.head_mask is None else taps.head_mask
                used[taps.rows] += 1
        # (B, L, C, M, T) -> (B, L, M, C, T): one bag per (sample, cell, head)
        rows = rows.transpose(2, 3).reshape(batch * queries * self.heads, slots * self.kernel)
        return rows, keep.transpose(2, 3).contiguous()


class GeometryKernelAttention(nn.Module):
    """GKT cross-attention from BEV queries to multi-camera features.

    Args:
        embed_dims: d.
        num_heads: M, equal to the number of pillar heights.
        kernel_size: (rows, cols), both odd.
        dropout: dropout before the residual.
        sampling: ``insmapper`` or ``maptr`` (see the module docstring).
    """

    def __init__(self, embed_dims: int, num_heads: int, kernel_size: tuple[int, int],
                 dropout: float = 0.1, sampling: str = 'insmapper') -> None:
        super().__init__()
        self.num_heads = num_heads
        self.maptr = sampling == 'maptr'
        rows, cols = kernel_size
        dr, dc = torch.meshgrid(torch.arange(rows) - rows // 2, torch.arange(cols) - cols // 2,
                                indexing='ij')
        offsets = torch.stack([dc, dr], -1)  # (rows, cols, 2) (col, row)
        if self.maptr:
            offsets = offsets.transpose(0, 1)  # MapTR's grid_offsets: x-major
        self.register_buffer('kernel_offsets', offsets.reshape(-1, 2),
                             persistent=False)  # (T, 2) (col, row)
        self.attention_weights = nn.Linear(embed_dims, num_heads * rows * cols)
        self.value_proj = nn.Linear(embed_dims, embed_dims)
        self.output_proj = nn.Linear(embed_dims, embed_dims)
        self.dropout = nn.Dropout(dropout)
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        nn.init.xavier_uniform_(self.value_proj.weight)
        nn.init.zeros_(self.value_proj.bias)
        nn.init.xavier_uniform_(self.output_proj.weight)
        nn.init.zeros_(self.output_proj.bias)

    def gather_plan(self, uv_cells: torch.Tensor, valid: torch.Tensor,
                    feature_size: tuple[int, int]) -> GatherPlan:
        """The taps of every camera, from the projected pillar points alone (no features).

        Args:
            uv_cells: (B, N, L, M, 2) projected pillar points in feature-map cells.
            valid: (B, N, L, M) bool.
            feature_size: (h, w) of the feature map.

        Returns:
            the :class:`GatherPlan` :meth:`forward` uses.
        """
        h, w = feature_size
        batch, cams, queries = valid.shape[:3]
        cell = uv_cells if self.maptr else torch.floor(uv_cells).long()  # (col, row)
        hits = torch.zeros(batch, queries, dtype=torch.float32, device=valid.device)
        taps = []
        for b in range(batch):
            per_camera: list[CameraTaps | None] = []
            for n in range(cams):
                seen = valid[b, n].any(-1)  # (L,)
                rows = seen.nonzero(as_tuple=True)[0]
                if rows.numel() == 0:
                    per_camera.append(None)
                    continue
                # (L', M, 1, 2) + (T, 2) -> (L', M, T, 2)
                pos = cell[b, n, rows][:, :, None, :] + self.kernel_offsets
                if self.maptr:  # MapTR rounds after adding the offset, in float32
                    pos = pos.round().long()
                col = pos[..., 0].clamp(0, w - 1)
                row = pos[..., 1].clamp(0, h - 1)
                head_mask = None if self.maptr else valid[b, n, rows].float()[:, :, None]
                per_camera.append(CameraTaps(rows, row * w + col, head_mask))
                hits[b, rows] += 1.0
            taps.append(tuple(per_camera))
        return GatherPlan(tuple(taps), hits, h * w, self.num_heads,
                          self.kernel_offsets.shape[0])

    def forward(self, query: torch.Tensor, query_pos: torch.Tensor, features: torch.Tensor,
                uv_cells: torch.Tensor, valid: torch.Tensor,
                plan: GatherPlan | None = None) -> torch.Tensor:
        """Gather image features for every BEV query.

        Args:
            query: (B, L, d) BEV content (the residual).
            query_pos: (B, L, d) BEV positional encoding.
            features: (B, N, d, h, w) camera features (camera embeddings already added).
            uv_cells: (B, N, L, M, 2) projected pillar points in feature-map cells
                (u / stride, v / stride).
            valid: (B, N, L, M) bool.
            plan: :meth:`gather_plan` of ``uv_cells`` and ``valid`` when already computed
                (the rig cache); None computes it.

        Returns:
            (B, L, d).
        """
        batch, cams, dims, h, w = features.shape
        queries = query.shape[1]
        heads = self.num_heads
        if plan is None:
            plan = self.gather_plan(uv_cells, valid, (h, w))
        logits = self.attention_weights(query if self.maptr else query + query_pos)
        logits = logits.view(batch, queries, heads, -1)  # (B, L, M, T)
        # (B, N, d, h, w) -> (B, N, h*w, d)
        tokens = features.flatten(3).transpose(2, 3)
        if not needs_reference_kernel(features, self.value_proj.weight):
            # a transposed 3-D input makes F.linear a batched matmul over a weight copy
            tokens = tokens.contiguous()
        # (B, N, h*w, d) -> (B, N, h*w, M, D)
        value = self.value_proj(tokens)
        value = value.view(batch, cams, h * w, heads, dims // heads)
        if needs_reference_kernel(value, logits):
            out = self._gather_per_camera(value, logits.softmax(-1), plan, query.dtype)
        else:
            out = self._gather_bags(value, last_axis_softmax(logits), plan, query.dtype)
        hits = plan.hits.to(out.dtype)
        out = out / hits.clamp(min=1.0)[..., None]
        return query + self.dropout(self.output_proj(out))

    @staticmethod
    def _gather_per_camera(value: torch.Tensor, weights: torch.Tensor, plan: GatherPlan,
                           dtype: torch.dtype) -> torch.Tensor:
        """The reference kernel: :func:`gkt_gather` per camera, summed into the seen cells.

        Args:
            value: (B, N, h*w, M, D) per-head camera features.
            weights: (B, L, M, T) softmax tap weights.
            plan: the :class:`GatherPlan`.
            dtype: of the result (the query's), also the dtype the sum runs in.

        Returns:
            (B, L, M * D): the sum over the cameras that see each cell.
        """
        batch, cams, _, heads, head_dims = value.shape
        out = torch.zeros(batch, weights.shape[1], heads, head_dims, dtype=dtype,
                          device=value.device)
        for b in range(batch):
            for n in range(cams):
                taps = plan.taps[b][n]
                if taps is None:
                    continue
                tap_weights = weights[b, taps.rows]
                if taps.head_mask is not None:  # ours: invalid heads contribute zero
                    tap_weights = tap_weights * taps.head_mask.to(weights.dtype)
                out[b, taps.rows] += gkt_gather(value[b, n], taps.index, tap_weights)
        return out.flatten(2)

    @staticmethod
    def _gather_bags(value: torch.Tensor, weights: torch.Tensor, plan: GatherPlan,
                     dtype: torch.dtype) -> torch.Tensor:
        """The inference kernel: :attr:`GatherPlan.bags` as one ``embedding_bag``, in float32.

        Same arguments and result as :meth:`_gather_per_camera`, but summed in float32 also
        under autocast (then cast to ``dtype``): one fused gather instead of the per-camera
        loop's 15 gathers, multiplies and adds per camera.
        """
        batch, _, _, heads, head_dims = value.shape
        queries = weights.shape[1]
        rows, keep = plan.bags
        compute = torch.promote_types(value.dtype, torch.float32)  # bf16 / fp16 -> float32
        with full_precision(value):
            # (B, L, M, 1, T) * (B, L, M, C, T) -> (B*L*M, C*T) per-tap weights
            tap_weights = (weights.to(compute)[:, :, :, None, :] * keep).reshape(rows.shape)
            table = value.to(compute).reshape(-1, head_dims)  # (B*N*h*w*M, D)
            out = F.embedding_bag(rows, table, per_sample_weights=tap_weights, mode='sum')
        # (B*L*M, D) -> (B, L, M*D)
        return out.view(batch, queries, heads * head_dims).to(dtype)


class GKTEncoderLayer(nn.Module):
    """BEV self-attention -> norm -> GKT cross-attention -> norm -> FFN -> norm.

    The self-attention is :class:`DeformableAttention` (ours) or MapTR's
    :class:`TemporalSelfAttention` in single-frame mode (``self_attention = 'temporal'``).
    """

    def __init__(self, embed_dims: int, ffn_dims: int, self_attn_heads: int,
                 self_attn_points: int, num_gkt_heads: int, kernel_size: tuple[int, int],
                 dropout: float, self_attention: str = 'deformable',
                 sampling: str = 'insmapper') -> None:
        super().__init__()
        if self_attention == 'temporal':
            self.self_attn: nn.Module = TemporalSelfAttention(embed_dims, self_attn_heads,
                                                              self_attn_points, dropout)
        else:
            self.self_attn = DeformableAttention(embed_dims, self_attn_heads, self_attn_points,
                                                 dropout)
        self.norm1 = nn.LayerNorm(embed_dims)
        self.cross_attn = GeometryKernelAttention(embed_dims, num_gkt_heads, kernel_size,
                                                  dropout, sampling)
        self.norm2 = nn.LayerNorm(embed_dims)
        self.ffn = nn.Sequential(nn.Linear(embed_dims, ffn_dims), nn.ReLU(inplace=True),
                                 nn.Dropout(dropout), nn.Linear(ffn_dims, embed_dims),
                                 nn.Dropout(dropout))
        self.norm3 = nn.LayerNorm(embed_dims)

    def forward(self, bev: torch.Tensor, bev_pos: torch.Tensor, bev_shape: tuple[int, int],
                bev_ref: torch.Tensor, features: torch.Tensor, uv_cells: torch.Tensor,
                valid: torch.Tensor, plan: GatherPlan | None = None) -> torch.Tensor:
        """(B, Y*X, d) BEV queries -> (B, Y*X, d); see :class:`GeometryKernelAttention`."""
        bev = self.norm1(self.self_attn(bev, bev_pos, bev, bev_shape, bev_ref))
        bev = self.norm2(self.cross_attn(bev, bev_pos, features, uv_cells, valid, plan))
        return self.norm3(bev + self.ffn(bev))


class GKTViewTransformer(nn.Module):
    """Camera features -> BEV features.

    Args:
        embed_dims: d.
        ffn_dims: FFN hidden width.
        bev_x: X cells along base_link x.
        bev_y: Y cells along base_link y.
        bev_range_m: (x_min, x_max, y_min, y_max).
        pillar_heights_m: z of the pillar points, one GKT head each.
        kernel_size: (rows, cols).
        num_layers: encoder layers.
        num_cameras: N, for the learned camera embeddings.
        self_attn_heads: heads of the BEV self-attention.
        self_attn_points: points per head of the BEV self-attention.
        dropout: dropout.
        feature_stride: input pixels per feature-map cell (32 for ResNet C5).
        self_attention: ``deformable`` or ``temporal`` (MapTR's TemporalSelfAttention).
        sampling: ``insmapper`` or ``maptr`` GKT sampling (module docstring).
        can_bus: add MapTR's can_bus MLP output to every BEV query.
        level_embed: add MapTR's (single) feature-level embedding to the camera features.

    Attributes:
        rig_cache: reuse the last rig's projected cells and :class:`GatherPlan` while the
            projections, image size and feature-map size are unchanged (eval mode only; off by
            default, :class:`~insmapper_ros.model.mapper.MapPredictor` turns it on), and the
            BEV inputs of :meth:`_bev_inputs` while their weights are.
    """

    def __init__(self, embed_dims: int, ffn_dims: int, bev_x: int, bev_y: int,
                 bev_range_m: tuple[float, float, float, float],
                 pillar_heights_m: tuple[float, ...], kernel_size: tuple[int, int],
                 num_layers: int, num_cameras: int, self_attn_heads: int,
                 self_attn_points: int, dropout: float, feature_stride: int = 32,
                 self_attention: str = 'deformable', sampling: str = 'insmapper',
                 can_bus: bool = False, level_embed: bool = False) -> None:
        super().__init__()
        self.bev_shape = (bev_y, bev_x)
        self.feature_stride = feature_stride
        self.rig_cache = False
        self._cached_rig: tuple[tuple, tuple[torch.Tensor, torch.Tensor, GatherPlan]] | None = None
        self._cached_bev_inputs: tuple[tuple, tuple[torch.Tensor, ...]] | None = None
        self.min_depth = MAPTR_MIN_DEPTH if sampling == 'maptr' else _MIN_DEPTH_M
        self.can_bus_mlp = CanBusMLP(embed_dims) if can_bus else None
        self.level_embeds = (nn.Parameter(torch.empty(1, embed_dims).normal_())
                             if level_embed else None)
        self.bev_queries = nn.Embedding(bev_y * bev_x, embed_dims)
        # MapTR's LearnedPositionalEncoding: half the channels from x, half from y
        self.pos_x = nn.Embedding(bev_x, embed_dims // 2)
        self.pos_y = nn.Embedding(bev_y, embed_dims - embed_dims // 2)
        self.cams_embeds = nn.Parameter(torch.empty(num_cameras, embed_dims).normal_())
        self.layers = nn.ModuleList(
            GKTEncoderLayer(embed_dims, ffn_dims, self_attn_heads, self_attn_points,
                            len(pillar_heights_m), kernel_size, dropout, self_attention,
                            sampling)
            for _ in range(num_layers))
        x0, x1, y0, y1 = bev_range_m
        ref_x = (torch.arange(bev_x, dtype=torch.float32) + 0.5) / bev_x
        ref_y = (torch.arange(bev_y, dtype=torch.float32) + 0.5) / bev_y
        grid_y, grid_x = torch.meshgrid(ref_y, ref_x, indexing='ij')  # (Y, X)
        ref = torch.stack([grid_x, grid_y], -1).view(-1, 2)  # (Y*X, 2) row-major over y
        self.register_buffer('bev_ref', ref, persistent=False)
        heights = torch.tensor(pillar_heights_m, dtype=torch.float32)
        xy_m = ref * torch.tensor([x1 - x0, y1 - y0]) + torch.tensor([x0, y0])
        pillars = torch.cat([xy_m[:, None, :].expand(-1, len(heights), 2),
                             heights[None, :, None].expand(len(ref), -1, 1)], -1)
        self.register_buffer('pillar_points_m', pillars, persistent=False)  # (Y*X, Z, 3)

    def positional_encoding(self) -> torch.Tensor:
        """(Y*X, d) learned positional encoding, row-major over y."""
        bev_y, bev_x = self.bev_shape
        pos = torch.cat([self.pos_x.weight[None, :, :].expand(bev_y, -1, -1),
                         self.pos_y.weight[:, None, :].expand(-1, bev_x, -1)], -1)
        return pos.flatten(0, 1)

    def _bev_inputs(self, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(1, Y*X, d) BEV queries, (1, Y*X, d) positional encoding, (1, Y*X, 2) references.

        In ``dtype``. They depend on the weights only: with :attr:`rig_cache` on, in eval mode
        and without autograd (and not while tracing) they are kept while those weights
        (identity and version counter), their device and ``dtype`` are unchanged, as the rig.
        """
        params = (self.bev_queries.weight, self.pos_x.weight, self.pos_y.weight)
        key = None
        if (self.rig_cache and not self.training and not torch.is_grad_enabled()
                and not torch.jit.is_tracing()):
            # the device too: .to() keeps a parameter's identity and version counter
            key = (dtype, str(self.bev_ref.device), tuple((id(p), p._version) for p in params))
            if self._cached_bev_inputs is not None and self._cached_bev_inputs[0] == key:
                return self._cached_bev_inputs[1]
        inputs = (self.bev_queries.weight.to(dtype)[None],
                  self.positional_encoding().to(dtype)[None], self.bev_ref.to(dtype)[None])
        if key is not None:
            self._cached_bev_inputs = (key, inputs)
        return inputs

    def rig_geometry(self, projections: torch.Tensor, image_size: tuple[int, int],
                     feature_size: tuple[int, int]
                     ) -> tuple[torch.Tensor, torch.Tensor, GatherPlan]:
        """What depends on the rig alone: projected pillar cells, validity and gather plan.

        Served from the rig cache when :attr:`rig_cache` is on, the module is in eval mode and
        the projection values, image size and feature-map size equal the last call's.

        Args:
            projections: (B, N, 4, 4) BEV frame -> input pixels.
            image_size: (H, W) of the padded network input.
            feature_size: (h, w) of the camera feature map.

        Returns:
            uv_cells (B, N, L, M, 2) float32 in feature-map cells, valid (B, N, L, M) bool and
            the :class:`GatherPlan` of the cross-attention.
        """
        key = None
        if self.rig_cache and not self.training:
            key = (projections.detach().float().cpu().numpy().tobytes(),
                   tuple(projections.shape), str(projections.device), tuple(image_size),
                   tuple(feature_size))
            if self._cached_rig is not None and self._cached_rig[0] == key:
                return self._cached_rig[1]
        # float32 even under autocast: in bf16 the pillar points land a median 0.6 px off and
        # 2.5 % of them in another feature cell
        with full_precision(projections):
            uv_norm, valid = project_points(self.pillar_points_m.float(), projections.float(),
                                            image_size, self.min_depth)
        height, width = image_size
        cells_per_norm = torch.tensor([width / self.feature_stride, height / self.feature_stride],
                                      dtype=uv_norm.dtype, device=uv_norm.device)
        if self.min_depth == MAPTR_MIN_DEPTH:  # MapTR multiplies by the feature map's (w, h)
            cells_per_norm = torch.tensor([feature_size[1], feature_size[0]],
                                          dtype=uv_norm.dtype, device=uv_norm.device)
        uv_cells = uv_norm * cells_per_norm  # (B, N, L, M, 2) in feature-map cells
        plan = self.layers[0].cross_attn.gather_plan(uv_cells, valid, feature_size)
        if key is not None:
            self._cached_rig = (key, (uv_cells, valid, plan))
        return uv_cells, valid, plan

    def forward(self, features: torch.Tensor, projections: torch.Tensor,
                image_size: tuple[int, int],
                can_bus: torch.Tensor | None = None) -> torch.Tensor:
        """Lift camera features to the BEV.

        Args:
            features: (B, N, d, h, w) neck features.
            projections: (B, N, 4, 4) BEV frame -> input pixels.
            image_size: (H, W) of the padded network input.
            can_bus: (B, 18) float, MapTR's can_bus vector as its MLP sees it (entries 0-2 and
                17 zero in single-frame mode, see :func:`..maptr_encoder.single_frame_can_bus`);
                used only with ``can_bus`` on, where None means zeros.

        Returns:
            (B, d, Y, X) BEV features.
        """
        batch, cams = features.shape[:2]
        if cams != self.cams_embeds.shape[0]:
            raise ValueError(f'got {cams} cameras, the model has {self.cams_embeds.shape[0]}')
        features = features + self.cams_embeds.to(features.dtype)[None, :, :, None, None]
        if self.level_embeds is not None:
            features = features + self.level_embeds[0].to(features.dtype)[None, None, :, None,
                                                                          None]
        uv_cells, valid, plan = self.rig_geometry(projections, image_size,
                                                  tuple(features.shape[-2:]))
        bev, pos, ref = (t.expand(batch, -1, -1) for t in self._bev_inputs(features.dtype))
        if self.can_bus_mlp is not None:
            if can_bus is None:
                can_bus = features.new_zeros(batch, self.can_bus_mlp.num_values)
            bev = bev + self.can_bus_mlp(can_bus.to(features.dtype))[:, None, :]
        for layer in self.layers:
            bev = layer(bev, pos, self.bev_shape, ref, features, uv_cells, valid, plan)
        # (B, Y*X, d) -> (B, d, Y, X)
        return bev.transpose(1, 2).reshape(batch, -1, *self.bev_shape)
