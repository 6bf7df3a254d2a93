# The FPV diffusion planner (planners/weights/fpv.pt) from scratch, in one run.
# The committed weights came from two epoch-based runs (17 epochs on 4,000 house samples, then 9 on the full
# mixed data; docs/planners.md); this config trains the same network on the full data for the same 26 epochs.
# It needs a GPU (or a day of CPU); it has not been run yet.
planner: fpv
description: FPV planner, RGB-D, houses and arenas

model:
  image_hw: [48, 64]               # the FPV camera's 87 x 58 deg at 64 px across
  occupancy_channel: false         # its depth channel already carries the obstacles
  unet: {image_channels: 4, patch: 2, widths: [16, 32, 64, 128], enc_widths: [32, 48, 64, 128], mid_blocks: 1,
         time_dim: 64}
  endpoint_radius_px: 1.5
  traj_halfwidth_px: 1
  T: 100

data:                              # = dataset build --planner fpv (train 10,000, val 1,500)
  seed: 0
  train: 10000
  val: 1500

optim:
  steps: 8125                      # 26 epochs of 312 steps
  batch_size: 32
  lr: 1.0e-3
  weight_decay: 1.0e-4
  warmup_steps: 200
  anneal_steps: 2500
  anneal_floor: 0.05
  ema_decay: 0.999
  grad_clip: 1.0
  seed: 0
  augment: hflip                   # left-right mirror only
  t_bias_power: 2.0

checkpoint:
  every: 1000

output:
  dir: data/train/fpv
  export: planners/weights/fpv.pt
