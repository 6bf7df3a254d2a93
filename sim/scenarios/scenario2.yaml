# Paper, Scenario 2: adaptive multi-view target selection (paper: 70 %, 7/10; failures were NMPC hovering in a
# local minimum near obstacles in a cluttered layout).
name: scenario2
title: Adaptive multi-view target selection
paper_success_rate: 0.7
drone_start: {x: 0.0, y: -1.1, yaw_deg: 90}
floor_material: concrete
objects:
  # clearly visible ahead in the FPV
  - {kind: drawer, id: drawer_0, x: -0.45, y: -0.05, yaw_deg: 0}
  # beside and behind the drone's field of view: only the top view sees it
  - {kind: blue_box, id: blue_box_0, x: 0.85, y: -0.95, yaw_deg: 30}
  # a cluttered middle: the straight line to the blue box is blocked
  - {kind: bin, id: bin_0, x: 0.35, y: -0.55}
  - {kind: chair, id: chair_0, x: 0.45, y: 0.25, yaw_deg: 20}
  - {kind: red_box, id: red_box_0, x: 1.00, y: -0.30, yaw_deg: 10}
  - {kind: plant, id: plant_0, x: -0.90, y: 0.80}
requests:
  - instruction: find the drawer and the blue box
    targets: [drawer, blue_box]
