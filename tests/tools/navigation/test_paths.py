"""A* on the flight grid from a start that sits on an inflated margin."""

from __future__ import annotations

import math

from tools.navigation.paths import astar_length, free_with_start, grid_cell
from world.occupancy import occupancy_grid
from world.scene import Scene


def test_a_drone_at_the_geofence_edge_can_still_be_routed_from():
    """The flight grid keeps 0.25 m from the arena's walls, the onboard geofence only 0.2 m: a take-off that
    drifted to the fence's edge (0.2 m from the wall, SITL scenario 1) starts on an occupied cell. The
    reachability check must let the search leave it, as the A* planner does, or it refuses a flyable plan."""
    scene = Scene()
    grid = occupancy_grid(scene, z_flight=1.0, inflate_m=0.25)
    start, goal = (0.0, scene.arena.ymin + 0.2), (0.0, 0.0)
    s = grid_cell(grid, start)
    assert not grid.free[s]                                   # the start sits on the wall's margin
    assert free_with_start(grid, s)[s]
    assert math.isfinite(astar_length(grid, start, goal))
    assert abs(astar_length(grid, start, goal) - 1.3) < 0.15  # straight in, not a detour
