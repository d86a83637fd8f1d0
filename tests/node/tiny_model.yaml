preset: custom
embed_dims: 32
ffn_dims: 64
dropout: 0.1
num_classes: 4
bev_range_m:
- -30.0
- 30.0
- -15.0
- 15.0
input:
  num_cameras: 2
  height: 64
  width: 96
  mean:
  - 123.675
  - 116.28
  - 103.53
  std:
  - 58.395
  - 57.12
  - 57.375
backbone:
  depth: 18
  frozen_stages: 1
  norm_eval: true
view_transform:
  bev_x: 20
  bev_y: 10
  num_layers: 1
  pillar_heights_m:
  - -0.5
  - 0.5
  kernel_rows: 3
  kernel_cols: 5
  self_attn_heads: 2
  self_attn_points: 4
queries:
  num_instances: 10
  num_points: 20
  scheme: hybrid
  fusion: attention
  fusion_ffn_hidden: 64
decoder:
  num_layers: 1
  num_heads: 2
  num_points: 4
  aggregation: inner
  aggregation_position: after_cross
  blocking_epsilon: 0.1
aux:
  one_to_many_groups: 0
  bev_seg_classes: 0
