# The top-view diffusion planner (planners/weights/topview.pt) from scratch, in one run.
# The committed weights were not made by this file: they come from a chain of epoch-based runs (RGB only on
# houses, then mixed houses/arenas, a fourth input channel for the map added with --init-from, a map-style
# fine-tune; docs/planners.md). This config trains the same network on the same final data mix for about as
# many steps as that chain took in all (~116 epochs of 10,000 samples) with the map channel from the start.
# It needs a GPU (or days of CPU); it has not been run yet.
planner: topview
description: top-view planner, RGB + known-obstacle map, houses / arenas / map styles

model:
  image_hw: [64, 64]
  occupancy_channel: true
  unet: {image_channels: 4, patch: 2, widths: [16, 32, 64, 128], enc_widths: [32, 48, 64, 128], mid_blocks: 1,
         time_dim: 64}
  endpoint_radius_px: 1.5
  traj_halfwidth_px: 1
  T: 100

data:                              # = dataset build --planner topview --n 10000 --map-styles 0.4 (val 1,000)
  seed: 0
  train: 10000
  val: 1000
  map_styles: 0.4
  size_px: 64

optim:
  steps: 36000                     # 312 steps an epoch at batch 32: ~115 epochs
  batch_size: 32
  lr: 1.0e-3
  weight_decay: 1.0e-4
  warmup_steps: 200
  anneal_steps: 2500               # the last 8 epochs, down to 5 % of lr
  anneal_floor: 0.05
  ema_decay: 0.999
  grad_clip: 1.0
  seed: 0
  augment: dihedral                # the 8 symmetries of a floor plan
  t_bias_power: 2.0
  occupancy_blank: 0.2             # the map withheld wholly in 20 % of samples ...
  obstacle_drop: 0.3               # ... and obstacle by obstacle in 30 %

checkpoint:
  every: 1000

output:
  dir: data/train/topview
  export: planners/weights/topview.pt
