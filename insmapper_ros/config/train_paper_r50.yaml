# The paper setting (docs/spec/model.md section 5): MapTR-tiny schedule, 8 GPUs x batch 4,
# 24 epochs
# of nuScenes train (28130 samples -> 879 steps per epoch at batch 32, 21096 steps).
# torchrun --nproc_per_node 8 -m insmapper_ros.cli train \
#     --config insmapper_ros/config/train_paper_r50.yaml --train <nuScenes train bags> \
#     --val <nuScenes val bags> --out runs/paper_r50
model: paper_r50
train:
  lr: 6.0e-4
  weight_decay: 0.01
  backbone_lr_mult: 0.1
  warmup_steps: 500
  max_steps: 21096
  batch_size: 4
  grad_clip: 35.0
  seed: 0
  precision: auto
  photometric: true
  grid_mask: true
  checkpoint_every: 879
  log_every: 50
  val_every: 0
  keep_checkpoints: 3
