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


def _two_boxes(gap_m: float, width_m: float = 0.3):
    """Two tall boxes ``width_m`` wide side by side across x = 0, ``gap_m`` apart (faces)."""
    from tests.tools.scenes import arena, context, obj

    half = gap_m / 2 + width_m / 2
    scene = arena([obj("blue_box", -half, 0.0, size=(width_m, 0.3, 1.5)),
                   obj("black_box", half, 0.0, size=(width_m, 0.3, 1.5))])
    return context(scene)


def test_a_path_through_a_gap_the_nmpc_stalls_in_is_rejected_and_a_star_goes_around():
    """Generated trial 137: a 0.47 m gap clears the footprint check (0.15 m from each face) but not the NMPC's
    obstacle cost, which acts 0.30 m beyond each covering cylinder; the NMPC stalled in front of it."""
    import numpy as np

    from tools.navigation.paths import astar_path, check_path

    straight = np.array([[0.0, -1.0, 1.0], [0.0, 1.0, 1.0]])
    narrow = _two_boxes(0.47)
    try:
        assert "squeezes between two obstacles" in check_path(narrow, straight, (0.0, 1.0), 1.0)
        route = astar_path(narrow, (0.0, -1.0), (0.0, 1.0), 1.0)
        assert route is not None and np.abs(route[:, 0]).max() > 0.5  # around a box, not between them
    finally:
        narrow.close()
    wide = _two_boxes(1.0)
    try:
        assert check_path(wide, straight, (0.0, 1.0), 1.0) is None
    finally:
        wide.close()


def test_a_gap_that_is_the_only_way_is_still_flown():
    """Boxes 1.2 m wide leave a 0.6 m gap as the only passage across the 3 m arena: the path through it is
    accepted and A* takes it (trial 123 flies such a gap; refusing it left the target unreachable)."""
    import numpy as np

    from tools.navigation.paths import astar_path, check_path, nmpc_squeezed

    ctx = _two_boxes(0.6, width_m=1.2)
    try:
        straight = np.array([[0.0, -1.0, 1.0], [0.0, 1.0, 1.0]])
        assert nmpc_squeezed(ctx, np.array([[0.0, 0.0]]), 1.0)[0]
        assert check_path(ctx, straight, (0.0, 1.0), 1.0) is None
        route = astar_path(ctx, (0.0, -1.0), (0.0, 1.0), 1.0)
        assert route is not None and np.abs(route[:, 0]).max() < 0.2
    finally:
        ctx.close()


def test_the_squeezed_cells_are_computed_once_per_map_and_altitude(monkeypatch):
    """check_path and A* share one squeezed-cell mask per altitude (a relay search checks up to 200 links); the
    same verdicts as computing it each time."""
    import numpy as np

    from tools.navigation import paths

    calls = []
    real = paths._squeezed_cells
    monkeypatch.setattr(paths, "_squeezed_cells", lambda *a: calls.append(a[2]) or real(*a))
    ctx = _two_boxes(0.47)
    try:
        straight = np.array([[0.0, -1.0, 1.0], [0.0, 1.0, 1.0]])
        for _ in range(3):
            assert "squeezes between two obstacles" in paths.check_path(ctx, straight, (0.0, 1.0), 1.0)
            assert paths.astar_path(ctx, (0.0, -1.0), (0.0, 1.0), 1.0) is not None
        assert calls == [1.0]
        paths.astar_path(ctx, (0.0, -1.0), (0.0, 1.0), 1.2)
        assert calls == [1.0, 1.2]  # another altitude, another mask
    finally:
        ctx.close()
