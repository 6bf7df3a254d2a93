# Paper, Scenario 1: multi-stage multi-view semantic navigation (paper: 80 %, 8/10; failures were VICON losses).
name: scenario1
title: Multi-stage multi-view semantic navigation
paper_success_rate: 0.8
drone_start: {x: 0.0, y: -1.1, yaw_deg: 90}
floor_material: mat
objects:
  # near and in front of the drone: the FPV view is best for it
  - {kind: fire_extinguisher, id: fire_extinguisher_0, x: 0.40, y: -0.35}
  # far side of the arena, behind a shelf as seen from the drone: the top view is best
  - {kind: blue_box, id: blue_box_0, x: -0.60, y: 0.60, yaw_deg: 15}
  - {kind: black_box, id: black_box_0, x: 0.65, y: 0.70, yaw_deg: -10}
  # at the edge of the top camera's 2 x 2 m coverage: cut off there, whole in the FPV after the first mission
  - {kind: drawer, id: drawer_0, x: 1.15, y: 0.05, yaw_deg: 90}
  # clutter
  - {kind: shelf, id: shelf_0, x: -0.35, y: -0.15, yaw_deg: 60, size: [0.8, 0.3, 1.1]}
  - {kind: plant, id: plant_0, x: -1.05, y: -0.75}
requests:
  - instruction: find the blue box, fire extinguisher, and the black box
    targets: [fire_extinguisher, blue_box, black_box]   # the order the paper's agent flew them in
  - instruction: find the drawer
    targets: [drawer]
