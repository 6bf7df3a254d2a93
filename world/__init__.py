"""The runtime world model: what the system knows of the arena, real or simulated.

Scene geometry and the object catalogue (scene, catalogue), pinhole cameras and projection (camera),
occupancy and clearance at flight altitude (occupancy), grid A* (astar), what motion capture reports
(tracking) and one synchronised observation plus the interface of whatever delivers it (observation).
A real site ships this package without ``sim/``; see docs/architecture.md.
"""
