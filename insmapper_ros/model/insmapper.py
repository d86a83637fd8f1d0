"""The InsMapper network and its one builder, :func:`build_model`.

MapTR is this network with the three inner-instance modules off (``hierarchical`` queries,
fusion ``none``, aggregation ``off``) and MapTR's encoder switches on (``view_transform``:
``temporal`` self-attention, ``maptr`` GKT sampling, can_bus MLP, level embedding); the
``maptr_nano`` / ``maptr_tiny`` presets are exactly that, see
:mod:`insmapper_ros.model.config`.

Shape letters: B batch, N cameras, H/W padded input, h/w feature map, d embedding width,
X/Y BEV cells along base_link x/y, Q instances, P points per instance, K classes.

Data flow: images (B, N, 3, H, W) -> backbone (C5 or C4) -> one-level FPN (B, N, d, h, w) -> GKT
view transformer (B, d, Y, X) -> queries (Q*P, 2d) -> inner-instance query fusion -> decoder layers
(each with its own classification and regression heads) -> :class:`ModelOutput`.

With ``aux.pv_seg_weight`` > 0 and the module in training mode, a perspective-view segmentation
head (:class:`~insmapper_ros.model.heads.PvSegmentationHead`) reads the neck features of every
camera (MapTRv2's PV aid); in eval mode it is not run, so inference costs nothing extra. The
depth head of ``aux.depth_weight`` > 0 (:class:`~insmapper_ros.model.heads.DepthHead`, MapTRv2's
depth supervision) works the same way.

With ``aux.one_to_many_groups`` = k > 0 and the module in training mode, the k*Q one-to-many
queries (:class:`~insmapper_ros.model.queries.OneToManyQueries`) run through the same fusion,
reference-point layer, decoder and heads in a second pass over the same BEV features. That is
MapTRv2's joint pass with a self-attention mask between the two sets, computed without the
mask: no attention crosses the sets and every other operation works per query or per
instance, so the one-to-one outputs are exactly those of k = 0 (the one-to-one pass also runs
first, so it draws the same dropout and random-blocking numbers). In eval mode the extra
queries are not run.

Query cache (inference): the one-to-one queries' positional part, fused content and initial
reference points depend on the weights alone (queries, fusion, reference-point layer). In eval
mode without autograd and outside a trace they are computed once for batch 1 and reused while
the weights of those modules (their identity and in-place version counters), the dtype and the
autocast state are unchanged; training always recomputes them.
"""

from __future__ import annotations

import torch
from torch import nn

from insmapper_ros.errors import InputError
from insmapper_ros.model.aggregation import FeatureAggregation
from insmapper_ros.model.backbone import build_backbone
from insmapper_ros.model.config import ModelConfig
from insmapper_ros.model.decoder import DecoderLayer, MapDecoder
from insmapper_ros.model.gkt import GKTViewTransformer
from insmapper_ros.model.heads import (
    BevSegmentationHead,
    ClassificationHead,
    DepthHead,
    PvSegmentationHead,
    RegressionHead,
    full_precision,
    num_depth_bins,
)
from insmapper_ros.model.neck import SingleLevelFPN
from insmapper_ros.model.outputs import (
    DEPTH,
    ONE_TO_MANY_LOGITS,
    ONE_TO_MANY_POINTS,
    PV_SEG,
    LayerOutput,
    ModelOutput,
)
from insmapper_ros.model.queries import OneToManyQueries, QueryFusion, QueryGenerator


class InsMapper(nn.Module):
    """The network; build it with :func:`build_model`.

    Args:
        config: the resolved config (kept as ``self.config``).
        backbone, neck, view_transform, queries, fusion, decoder: the parts.
        cls_heads: one classification head per decoder layer.
        bev_seg_head: optional auxiliary BEV segmentation head.
        one_to_many: optional one-to-many queries (run in training mode only).
        pv_seg_head: optional perspective-view segmentation head (run in training mode only).
        depth_head: optional depth head (run in training mode only).
    """

    def __init__(self, config: ModelConfig, backbone: nn.Module, neck: SingleLevelFPN,
                 view_transform: GKTViewTransformer, queries: QueryGenerator,
                 fusion: QueryFusion, decoder: MapDecoder, cls_heads: list[ClassificationHead],
                 bev_seg_head: BevSegmentationHead | None,
                 one_to_many: OneToManyQueries | None = None,
                 pv_seg_head: PvSegmentationHead | None = None,
                 depth_head: DepthHead | None = None) -> None:
        super().__init__()
        self.config = config
        self.backbone = backbone
        self.neck = neck
        self.view_transform = view_transform
        self.queries = queries
        self.fusion = fusion
        self.reference_points = nn.Linear(config.embed_dims, 2)
        self.decoder = decoder
        self.cls_heads = nn.ModuleList(cls_heads)
        self.bev_seg_head = bev_seg_head
        self.one_to_many = one_to_many
        self.pv_seg_head = pv_seg_head
        self.depth_head = depth_head
        self._query_cache: tuple[tuple, tuple[torch.Tensor, ...]] | None = None

    def forward(self, images: torch.Tensor, projections: torch.Tensor,
                can_bus: torch.Tensor | None = None,
                backbone_features: torch.Tensor | None = None) -> ModelOutput:
        """Predict map instances for a batch of multi-camera frames.

        Args:
            images: (B, N, 3, H, W) float, ImageNet-normalised RGB, padded bottom/right to the
                config's input size (see :func:`insmapper_ros.model.preprocess.preprocess_frame`).
            projections: (B, N, 4, 4) float, BEV-frame homogeneous points -> pixel coordinates
                ``(u*z, v*z, z, 1)`` of the resized, padded input (MapTR's ``lidar2img``; the BEV
                frame is ``config.bev_frame``: base_link for our presets, LIDAR_TOP for MapTR's).
            can_bus: (B, 18) MapTR's single-frame can_bus vector, for models with
                ``view_transform.can_bus`` (None = zeros); ignored otherwise.
            backbone_features: (B, N, C, h, w) the backbone's output for ``images``, computed
                earlier (frozen-backbone training, :mod:`insmapper_ros.training.feature_cache`);
                the backbone is then not run and ``images`` only gives the input size.

        Returns:
            :class:`ModelOutput`: ``pred_logits`` (B, Q, K), ``pred_points`` (B, Q, P, 2)
            normalised over the BEV range, ``aux_outputs`` for every earlier decoder layer, and
            ``extras['bev_seg']`` (B, K_seg, X, Y) when the BEV segmentation head is on. In
            training mode with one-to-many queries also ``extras[ONE_TO_MANY_LOGITS]``
            (L, B, k*Q, K) and ``extras[ONE_TO_MANY_POINTS]`` (L, B, k*Q, P, 2), every decoder
            layer, first layer first, with the PV segmentation head ``extras[PV_SEG]``
            (B, N, 1, h, w) and with the depth head ``extras[DEPTH]`` (B, N, D, h, w) (see
            :mod:`insmapper_ros.model.outputs`).
        """
        cfg = self.config
        if images.dim() != 5 or images.shape[2] != 3:
            raise InputError(f'images must be (B, N, 3, H, W), got {tuple(images.shape)}')
        batch, cams, _, height, width = images.shape
        if cams != cfg.input.num_cameras:
            raise InputError(f'got {cams} cameras, the model expects {cfg.input.num_cameras}')
        if projections.shape != (batch, cams, 4, 4):
            raise InputError(f'projections must be {(batch, cams, 4, 4)}, '
                             f'got {tuple(projections.shape)}')
        features = self.image_features(images, backbone_features)
        bev = self.view_transform(features, projections, (height, width),
                                  can_bus)  # (B, d, Y, X)
        bev_shape = bev.shape[2:]
        bev_tokens = bev.flatten(2).transpose(1, 2)  # (B, Y*X, d)

        layers = self._decode(None, cfg.queries.num_instances, bev_tokens, tuple(bev_shape))
        extras = {}
        if self.bev_seg_head is not None:
            extras['bev_seg'] = self.bev_seg_head(bev)
        if self.pv_seg_head is not None and self.training:
            extras[PV_SEG] = self.pv_seg_head(features)
        if self.depth_head is not None and self.training:
            extras[DEPTH] = self.depth_head(features)
        if self.one_to_many is not None and self.training:
            many = self._decode(self.one_to_many(self.queries),
                                self.one_to_many.num_extra_instances, bev_tokens,
                                tuple(bev_shape))
            extras[ONE_TO_MANY_LOGITS] = torch.stack([m.pred_logits for m in many])
            extras[ONE_TO_MANY_POINTS] = torch.stack([m.pred_points for m in many])
        last = layers[-1]
        return ModelOutput(pred_logits=last.pred_logits, pred_points=last.pred_points,
                           aux_outputs=layers[:-1], extras=extras)

    def image_features(self, images: torch.Tensor,
                       backbone_features: torch.Tensor | None = None) -> torch.Tensor:
        """(B, N, 3, H, W) normalised images -> (B, N, d, h, w) neck features.

        ``backbone_features`` (B, N, C, h, w), when given, is the backbone's output for
        ``images`` (see :meth:`forward`): only the neck runs.
        """
        batch, cams = images.shape[:2]
        # (B, N, ...) -> (B*N, ...)
        if backbone_features is None:
            backbone_features = self.backbone(images.flatten(0, 1))
        else:
            backbone_features = backbone_features.flatten(0, 1)
        features = self.neck(backbone_features).contiguous()
        # (B*N, d, h, w) -> (B, N, d, h, w)
        return features.view(batch, cams, *features.shape[1:])

    def _prepared_queries(self, queries: torch.Tensor, batch: int, dtype: torch.dtype
                          ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Positional part, fused content and initial reference points of a query set.

        Args:
            queries: (Q'*P, 2d) query embeddings, instance-major.
            batch: B.
            dtype: the BEV features' dtype.

        Returns:
            (B, Q'*P, d) positional part, (B, Q'*P, d) fused content, (B, Q'*P, 2) float32
            normalised reference points.
        """
        dims = self.config.embed_dims
        query = queries.to(dtype)[None].expand(batch, -1, -1)  # (B, Q'*P, 2d)
        query_pos, content = query[..., :dims], query[..., dims:]
        content = self.fusion(query_pos, content)
        with full_precision(query_pos):  # the points stay float32 under autocast (heads.py)
            reference = self.reference_points(query_pos.float()).sigmoid()  # (B, Q'*P, 2)
        return query_pos, content, reference

    def _cached_queries(self, batch: int, dtype: torch.dtype
                        ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`_prepared_queries` of the one-to-one queries, cached (module docstring)."""
        if self.training or torch.is_grad_enabled() or torch.jit.is_tracing():
            return self._prepared_queries(self.queries(), batch, dtype)
        device = self.reference_points.weight.device
        params = [*self.queries.parameters(), *self.fusion.parameters(),
                  *self.reference_points.parameters()]
        key = (dtype, str(device), torch.is_autocast_enabled(device.type),
               torch.get_autocast_dtype(device.type),
               tuple((id(p), p._version) for p in params))
        if self._query_cache is None or self._query_cache[0] != key:
            self._query_cache = (key, self._prepared_queries(self.queries(), 1, dtype))
        return tuple(t.expand(batch, -1, -1) for t in self._query_cache[1])

    def _decode(self, queries: torch.Tensor | None, num_instances: int,
                bev_tokens: torch.Tensor, bev_shape: tuple[int, int]) -> list[LayerOutput]:
        """Fusion, reference points, decoder and heads for one query set.

        Args:
            queries: (Q'*P, 2d) query embeddings, instance-major (Q' = ``num_instances``), or
                None for the one-to-one queries (:meth:`_cached_queries`).
            num_instances: Q'.
            bev_tokens: (B, Y*X, d) BEV features.
            bev_shape: (Y, X).

        Returns:
            one :class:`LayerOutput` per decoder layer: (B, Q', K) logits and (B, Q', P, 2)
            normalised points.
        """
        batch = bev_tokens.shape[0]
        dims, num_p = self.config.embed_dims, self.config.queries.num_points
        if queries is None:
            query_pos, content, reference = self._cached_queries(batch, bev_tokens.dtype)
        else:
            query_pos, content, reference = self._prepared_queries(queries, batch,
                                                                   bev_tokens.dtype)
        layer_features, layer_points = self.decoder(content, query_pos, bev_tokens, bev_shape,
                                                    reference)
        layers = []
        for cls_head, feats, points in zip(self.cls_heads, layer_features, layer_points,
                                           strict=True):
            # (B, Q'*P, d) -> (B, Q', P, d), classify the instance mean
            logits = cls_head(feats.view(batch, num_instances, num_p, dims).mean(2))
            layers.append(LayerOutput(pred_logits=logits,
                                      pred_points=points.view(batch, num_instances, num_p, 2)))
        return layers


def build_model(config: ModelConfig) -> InsMapper:
    """Wire the network from its config; the one place where alternatives are chosen.

    With ``aux.one_to_many_groups`` = 0 the state dict has no one-to-many entries; with k > 0
    it adds ``one_to_many.instance_embed.weight`` (k*Q, 2d), or ``one_to_many.point_embed.weight``
    (k*Q*P, 2d) for the ``basic`` scheme, initialised without moving the global RNG. With
    ``aux.pv_seg_weight`` > 0 it adds ``pv_seg_head.*``, initialised without moving the global
    RNG as well, so every other tensor draws the same initial values as without it; so does
    ``depth_head.*`` of ``aux.depth_weight`` > 0.
    """
    d, vt, dec, q = config.embed_dims, config.view_transform, config.decoder, config.queries
    backbone = build_backbone(config.backbone)
    neck = SingleLevelFPN(backbone.out_channels, d)
    view_transform = GKTViewTransformer(
        d, config.ffn_dims, vt.bev_x, vt.bev_y, config.bev_range_m, vt.pillar_heights_m,
        (vt.kernel_rows, vt.kernel_cols), vt.num_layers, config.input.num_cameras,
        vt.self_attn_heads, vt.self_attn_points, config.dropout,
        self_attention=vt.self_attention, sampling=vt.sampling, can_bus=vt.can_bus,
        level_embed=vt.level_embed, feature_stride=backbone.out_stride)
    queries = QueryGenerator(q.scheme, q.num_instances, q.num_points, d)
    fusion = QueryFusion(q.fusion, q.num_points, d, dec.num_heads, q.fusion_ffn_hidden,
                         config.dropout)
    layers = []
    for _ in range(dec.num_layers):
        aggregation = None
        if dec.aggregation != 'off':
            aggregation = FeatureAggregation(dec.aggregation, q.num_points, d, dec.num_heads,
                                             dec.blocking_epsilon, config.dropout)
        layers.append(DecoderLayer(d, config.ffn_dims, dec.num_heads, dec.num_points,
                                   aggregation, dec.aggregation_position == 'before_cross',
                                   config.dropout, dec.self_attn_heads,
                                   dec.self_attn_weight_dropout, dec.self_attention,
                                   q.num_points))
    decoder = MapDecoder(layers, [RegressionHead(d) for _ in range(dec.num_layers)])
    cls_heads = [ClassificationHead(d, config.num_classes) for _ in range(dec.num_layers)]
    bev_seg = (BevSegmentationHead(d, config.aux.bev_seg_classes)
               if config.aux.bev_seg_classes else None)
    groups = config.aux.one_to_many_groups
    one_to_many = (OneToManyQueries(q.scheme, groups, q.num_instances, q.num_points, d)
                   if groups else None)
    pv_seg = PvSegmentationHead(d) if config.aux.pv_seg_weight else None
    depth = DepthHead(d, num_depth_bins()) if config.aux.depth_weight else None
    return InsMapper(config, backbone, neck, view_transform, queries, fusion, decoder,
                     cls_heads, bev_seg, one_to_many, pv_seg, depth)
