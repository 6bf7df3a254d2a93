# A tiny top-view planner for tests: seconds on one CPU core. Same loop, data builder and outputs as the full
# configs; a 32 x 32 render, a two-level network of a few thousand parameters, 24 steps.
planner: topview
description: tiny top-view planner for the pipeline tests (not for flying)

model:
  image_hw: [32, 32]
  occupancy_channel: true          # RGB + the known-obstacle map, as the committed top-view planner
  unet: {image_channels: 4, patch: 2, widths: [8, 16], enc_widths: [8, 16], mid_blocks: 1, time_dim: 16}

data:                              # training.planner_dataset.build_split, cached by the hash of this section
  seed: 0
  train: 32
  val: 16
  size_px: 32

optim:
  steps: 24
  batch_size: 8
  lr: 3.0e-3
  warmup_steps: 4
  anneal_steps: 8
  ema_decay: 0.9
  grad_clip: 1.0
  seed: 0
  augment: dihedral

checkpoint:
  every: 6

output:
  dir: data/train/tiny_topview
