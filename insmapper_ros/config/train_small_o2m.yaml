# The small-model recipe (train_small.yaml) plus MapTRv2's one-to-many auxiliary queries
# (docs/training.md, "Convergence aids"), for an A/B comparison against train_small.yaml:
# insmapper train --config insmapper_ros/config/train_small_o2m.yaml \
#     --train data/worlds/train --val data/worlds/val --out runs/small_o2m --threads 1
# k = 2 groups (100 extra instance queries, training only) instead of MapTRv2's 6: our decoder's
# first self-attention runs over all point queries, so its cost grows with (k*Q*P)^2; measured
# with benchmarks/one_to_many_cost.py (small, batch 1, 1 thread, this 2-core CPU at load 3-5):
# k 0 1.3-1.6 s/step, k 1 1.7, k 2 3.5, k 3 4.8, k 6 24 s/step (6.9 GiB peak RSS).
# Inference (the node, evaluation) runs no extra queries; the checkpoint carries the extra
# embeddings, unused at inference.
model:
  preset: small
  aux:
    one_to_many_groups: 2
    one_to_many_weight: 1.0
train:
  lr: 2.0e-4
  weight_decay: 0.01
  backbone_lr_mult: 0.1
  warmup_steps: 300
  max_steps: 20000
  batch_size: 2
  grad_clip: 35.0
  seed: 0
  precision: auto
  photometric: true
  grid_mask: false
  checkpoint_every: 200
  log_every: 10
  val_every: 1000
  keep_checkpoints: 5
