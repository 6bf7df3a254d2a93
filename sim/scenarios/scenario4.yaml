# Paper, Scenario 4: semantic reasoning for safe landing-site selection (paper: 100 %, 10/10).
name: scenario4
title: Safe landing-site selection
paper_success_rate: 1.0
drone_start: {x: 0.0, y: -1.1, yaw_deg: 90}
floor_material: concrete
randomisation: {object_yaw_jitter_deg: 5.0}
objects:
  # two candidate pads; the left one is crowded by clutter on three sides, the right one is clear
  - {kind: landing_site, id: landing_site_0, x: -0.60, y: 0.40, size: [0.6, 0.6, 0.01]}
  - {kind: landing_site, id: landing_site_1, x: 0.60, y: 0.40, size: [0.6, 0.6, 0.01]}
  - {kind: bin, id: bin_0, x: 0.0, y: 0.45}
  - {kind: bin, id: bin_1, x: -1.15, y: 0.45}
  - {kind: red_box, id: red_box_0, x: -0.60, y: 1.05}
  - {kind: chair, id: chair_0, x: -0.60, y: -0.25, yaw_deg: 0}
requests:
  - instruction: find the cleanest landing site for the drone
    targets: [landing_site_1]   # an object id: the less cluttered pad
    land: true
