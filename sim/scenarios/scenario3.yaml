# Paper, Scenario 3: long-horizon multi-target navigation (paper: 70 %, 7/10; failures were NMPC deadlocks).
name: scenario3
title: Long-horizon multi-target navigation
paper_success_rate: 0.7
drone_start: {x: 0.0, y: -1.1, yaw_deg: 90}
floor_material: tiles
objects:
  # near the drone, in the FPV
  - {kind: briefcase, id: briefcase_0, x: -0.50, y: -0.45, yaw_deg: 10}
  - {kind: heater, id: heater_0, x: 0.55, y: -0.40, yaw_deg: -15}
  # behind a wide shelf as seen from the drone: the top view sees them
  - {kind: vacuum_cleaner, id: vacuum_cleaner_0, x: -0.70, y: 0.80, yaw_deg: 20}
  - {kind: water_can, id: water_can_0, x: 0.70, y: 0.80}
  - {kind: shelf, id: shelf_0, x: 0.0, y: 0.25, yaw_deg: 0, size: [1.2, 0.35, 1.1]}
  - {kind: bin, id: bin_0, x: -1.10, y: 0.10}
requests:
  - instruction: find the briefcase, vacuum cleaner, heater, and the water can
    targets: [briefcase, heater, vacuum_cleaner, water_can]
