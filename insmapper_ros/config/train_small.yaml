# Training of the old CPU model (small: ResNet-18 from scratch; docs/training.md, phases 1-2).
# insmapper train --config insmapper_ros/config/train_small.yaml \
#     --train data/worlds/train --val data/worlds/val --out runs/small
# MapTR-tiny's recipe scaled to a batch of 2 on a CPU (see docs/training.md): lr 6e-4 at
# batch 32 -> 2e-4 at batch 2 (square-root rule, rounded up), warm-up 300 steps.
model: small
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
