"""The InsMapper network and its one builder, :func:`build_model`.

Shape letters: B batch, N cameras, H/W padded input, h/w feature map, d embedding width,
X/Y BEV cells along base_link x/y, Q instances, P points per instance, K classes.

Data flow: images (B, N, 3, H, W) -> ResNet C5 -> one-level FPN (B, N, d, h, w) -> GKT view
transformer (B, d, Y, X) -> queries (Q*P, 2d) -> inner-instance query fusion -> decoder layers
(each with its own classification and regression heads) -> :class:`ModelOutput`.
"""

from __future__ import annotations

import torch
from torch import nn

from insmapper_ros.errors import ConfigError, InputError
from insmapper_ros.model.aggregation import FeatureAggregation
from insmapper_ros.model.backbone import ResNet
from insmapper_ros.model.config import ModelConfig
from insmapper_ros.model.decoder import DecoderLayer, MapDecoder
from insmapper_ros.model.gkt import GKTViewTransformer
from insmapper_ros.model.heads import BevSegmentationHead, ClassificationHead, RegressionHead
from insmapper_ros.model.neck import SingleLevelFPN
from insmapper_ros.model.outputs import LayerOutput, ModelOutput
from insmapper_ros.model.queries import QueryFusion, QueryGenerator


class InsMapper(nn.Module):
    """The network; build it with :func:`build_model`.

    Args:
        config: the resolved config (kept as ``self.config``).
        backbone, neck, view_transform, queries, fusion, decoder: the parts.
        cls_heads: one classification head per decoder layer.
        bev_seg_head: optional auxiliary BEV segmentation head.
    """

    def __init__(self, config: ModelConfig, backbone: ResNet, neck: SingleLevelFPN,
                 view_transform: GKTViewTransformer, queries: QueryGenerator,
                 fusion: QueryFusion, decoder: MapDecoder, cls_heads: list[ClassificationHead],
                 bev_seg_head: BevSegmentationHead | None) -> None:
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

    def forward(self, images: torch.Tensor, projections: torch.Tensor) -> ModelOutput:
        """Predict map instances for a batch of multi-camera frames.

        Args:
            images: (B, N, 3, H, W) float, ImageNet-normalised RGB, padded bottom/right to the
                config's input size (see :func:`insmapper_ros.model.preprocess.preprocess_frame`).
            projections: (B, N, 4, 4) float, base_link homogeneous points -> pixel coordinates
                ``(u*z, v*z, z, 1)`` of the resized, padded input (MapTR's ``lidar2img`` with
                base_link in place of LIDAR_TOP).

        Returns:
            :class:`ModelOutput`: ``pred_logits`` (B, Q, K), ``pred_points`` (B, Q, P, 2)
            normalised over the BEV range, ``aux_outputs`` for every earlier decoder layer, and
            ``extras['bev_seg']`` (B, K_seg, X, Y) when the BEV segmentation head is on.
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
        # (B, N, 3, H, W) -> (B*N, 3, H, W)
        features = self.neck(self.backbone(images.flatten(0, 1))).contiguous()
        # (B*N, d, h, w) -> (B, N, d, h, w)
        features = features.view(batch, cams, *features.shape[1:])
        bev = self.view_transform(features, projections, (height, width))  # (B, d, Y, X)
        bev_shape = bev.shape[2:]
        bev_tokens = bev.flatten(2).transpose(1, 2)  # (B, Y*X, d)

        dims = cfg.embed_dims
        query = self.queries().to(bev.dtype)[None].expand(batch, -1, -1)  # (B, Q*P, 2d)
        query_pos, content = query[..., :dims], query[..., dims:]
        content = self.fusion(query_pos, content)
        reference = self.reference_points(query_pos).sigmoid()  # (B, Q*P, 2)
        layer_features, layer_points = self.decoder(content, query_pos, bev_tokens,
                                                    tuple(bev_shape), reference)

        num_q, num_p = cfg.queries.num_instances, cfg.queries.num_points
        layers = []
        for cls_head, feats, points in zip(self.cls_heads, layer_features, layer_points,
                                           strict=True):
            # (B, Q*P, d) -> (B, Q, P, d), classify the instance mean
            logits = cls_head(feats.view(batch, num_q, num_p, dims).mean(2))
            layers.append(LayerOutput(pred_logits=logits,
                                      pred_points=points.view(batch, num_q, num_p, 2)))
        extras = {}
        if self.bev_seg_head is not None:
            extras['bev_seg'] = self.bev_seg_head(bev)
        last = layers[-1]
        return ModelOutput(pred_logits=last.pred_logits, pred_points=last.pred_points,
                           aux_outputs=layers[:-1], extras=extras)


def build_model(config: ModelConfig) -> InsMapper:
    """Wire the network from its config; the one place where alternatives are chosen.

    Raises:
        ConfigError: for a switch that is reserved but not implemented (one-to-many groups).
    """
    if config.aux.one_to_many_groups:
        raise ConfigError(f'aux.one_to_many_groups = {config.aux.one_to_many_groups} is '
                          'reserved for the training issue and not implemented; use 0')
    d, vt, dec, q = config.embed_dims, config.view_transform, config.decoder, config.queries
    backbone = ResNet(config.backbone.depth, config.backbone.frozen_stages,
                      config.backbone.norm_eval)
    neck = SingleLevelFPN(backbone.out_channels, d)
    view_transform = GKTViewTransformer(
        d, config.ffn_dims, vt.bev_x, vt.bev_y, config.bev_range_m, vt.pillar_heights_m,
        (vt.kernel_rows, vt.kernel_cols), vt.num_layers, config.input.num_cameras,
        vt.self_attn_heads, vt.self_attn_points, config.dropout)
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
                                   config.dropout))
    decoder = MapDecoder(layers, [RegressionHead(d) for _ in range(dec.num_layers)])
    cls_heads = [ClassificationHead(d, config.num_classes) for _ in range(dec.num_layers)]
    bev_seg = (BevSegmentationHead(d, config.aux.bev_seg_classes)
               if config.aux.bev_seg_classes else None)
    return InsMapper(config, backbone, neck, view_transform, queries, fusion, decoder,
                     cls_heads, bev_seg)
