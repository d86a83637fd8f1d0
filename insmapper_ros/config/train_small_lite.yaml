# Training of the shipped CPU model (insmapper_ros/checkpoints/insmapper_small_lite.safetensors),
# the small_lite preset: small with an ImageNet-pretrained EfficientNet-Lite0 at
# stride 16, trained end to end (docs/training.md, "The recipe").
# insmapper train --config insmapper_ros/config/train_small_lite.yaml \
#     --train data/worlds2/train data/worlds2/train_av2 --val data/worlds2/val \
#     --out runs/lite --threads 1
# lr 1.5e-3 and clip 150 were picked on the eight-frame test (benchmarks/eight_frame.py): the
# gradient norm runs at 40-130 under this recipe, so MapTR's clip of 35 clipped every step.
# The backbone is pretrained: lr x 0.1 keeps its ImageNet features while the rest catches up.
# The decoder's self-attention runs across the instances at each point index
# (decoder.self_attention: across_instances, docs/model.md "Decoder self-attention"): the same
# tensors as the paper's full attention over all point queries, about 0.65x the frame time.
model:
  preset: small_lite
  decoder:
    self_attention: across_instances
train:
  lr: 1.5e-3
  weight_decay: 0.01
  backbone_lr_mult: 0.1
  warmup_steps: 300
  max_steps: 30000
  batch_size: 2
  grad_clip: 150.0
  seed: 0
  precision: auto
  photometric: true
  grid_mask: false
  checkpoint_every: 200
  log_every: 10
  val_every: 1000
  keep_checkpoints: 5
