"""Whether a world path is flyable on the arena's obstacle map, and A* routes and lengths on its grid.

``check_path`` is the last word before a path goes to the drone: clearance along it, end near the goal, inside
the onboard geofence (the node refuses a whole leg with one waypoint outside), and no gap the onboard NMPC may
stall in when there is a way round (``squeeze_problem``).
"""

from __future__ import annotations

import numpy as np

from tools.context import ToolContext
from world.astar import astar
from world.geometry import densify, path_length

GOAL_TOLERANCE_M = 0.3     # the planned path must end this close to the goal
CLEARANCE_SLACK_M = 0.10   # a path may cut the inflated margin by this much (the NMPC keeps its own margin)
CHECK_STEP_M = 0.05        # spacing of the points a world path is checked at on the obstacle grid (its cell size)
# The NMPC's obstacle cost (control.obstacles) acts inside r + inflation of each covering cylinder. Into one
# obstacle's keep-out it deviates and passes; between two, the sideways pulls cancel and the costs add up along
# the path, so it may stall in front of the gap. Measured at 0.5 m/s between two facing cylinders: it passes
# 4.5 cm into both keep-outs and stalls at 5.5 cm. Generated trial 137 stalled so in a 0.47 m gap between two
# boxes that the footprint clearance allows; trial 123 flies a gap as deep whose approach differs, and has no
# other way. So such a gap is avoided where a way round exists, not refused.
SQUEEZE_M = 0.035


def check_path(ctx: ToolContext, path_world: np.ndarray, goal_xy, altitude: float) -> str | None:
    """None if the world path is flyable on the obstacle map, else why not."""
    if len(path_world) < 2:
        return "empty path"
    end = float(np.hypot(*(np.asarray(path_world[-1][:2]) - np.asarray(goal_xy))))
    if end > GOAL_TOLERANCE_M:
        return f"path ends {end:.2f} m from the goal"
    dense = densify(path_world, CHECK_STEP_M)
    outside, clear, near = _known_limits(ctx, dense[:, :2], altitude)
    out = np.flatnonzero(outside)
    if len(out):  # the onboard node would refuse the whole leg
        p = dense[out[0]]
        return f"path leaves the geofence at ({p[0]:.2f}, {p[1]:.2f})"
    # the first few centimetres may start inside the margin (the drone's own start position)
    bad = np.flatnonzero(near[3:])
    if len(bad):
        p = dense[3 + bad[0]]
        return f"path passes {clear[3 + bad[0]]:.2f} m from an obstacle at ({p[0]:.2f}, {p[1]:.2f})"
    return squeeze_problem(ctx, path_world, altitude)


def squeeze_problem(ctx: ToolContext, path_world: np.ndarray, altitude: float) -> str | None:
    """Why ``path_world`` should not be flown: it passes a gap the onboard NMPC may stall in (``nmpc_squeezed``)
    while A* finds a way round. None when it passes none, or when the gap is the only way (then it is flown:
    the threshold is measured between two facing cylinders, and the NMPC has flown such gaps elsewhere). Its
    first few centimetres are left out: the drone starts where it is."""
    path_world = np.asarray(path_world, float)
    dense = densify(path_world, CHECK_STEP_M)
    bad = np.flatnonzero(nmpc_squeezed(ctx, dense[3:, :2], altitude))
    if not len(bad) or _astar_cells(ctx, path_world[0, :2], path_world[-1, :2], altitude, True)[0] is None:
        return None
    p = dense[3 + bad[0]]
    return (f"path squeezes between two obstacles at ({p[0]:.2f}, {p[1]:.2f}), a gap the onboard NMPC may stall "
            "in, and there is a way round")


def nmpc_squeezed(ctx: ToolContext, xy: np.ndarray, altitude: float) -> np.ndarray:
    """Floor points (N, 2) -> (N,) bool: where the NMPC's obstacle residual (``control.obstacles``: softplus
    penetration of covering cylinder radius + inflation, times the vertical activation at flight ``altitude``)
    of two different obstacles each exceeds its value at ``SQUEEZE_M`` inside a fully active keep-out. The
    activation counts: flying 0.26 m over a 0.74 m table, its cylinder's cost is at 44 % strength."""
    from control.obstacles import ObstacleCostConfig, obstacle_residuals_at

    occ = ObstacleCostConfig()
    limit = float(np.log1p(np.exp(occ.alpha * SQUEEZE_M)) / occ.alpha)
    xy = np.atleast_2d(np.asarray(xy, float))
    # per obstacle: its largest cylinder residual at each point
    strongest = [np.zeros(len(xy))] + [obstacle_residuals_at(xy, altitude, group, occ).max(axis=1)
                                       for group in ctx.obstacle_map.cylinder_groups() if len(group)]
    if len(strongest) < 3:
        return np.zeros(len(xy), bool)
    second = np.sort(np.stack(strongest), axis=0)[-2]
    return second > limit


def _known_limits(ctx: ToolContext, xy: np.ndarray, altitude: float):
    """For world points (N, 2): (outside the geofence's margin, clearance [m] to the known obstacles, closer to
    them than a path may pass) — what ``check_path`` rejects."""
    xy = np.atleast_2d(np.asarray(xy, float))
    outside = ~ctx.arena.contains_xy(xy[:, 0], xy[:, 1], ctx.config.geofence_margin_m)
    clear = ctx.obstacle_map.clearance(xy, altitude)
    return outside, clear, clear < ctx.config.obstacle_inflation_m - CLEARANCE_SLACK_M


def known_blocked(ctx: ToolContext, altitude: float):
    """Floor points (N, 2) -> (N,) bool: where ``check_path`` would reject a path (outside the geofence, too near
    a known obstacle). The FPV planner steers its samples off these points as off its depth image's obstacles."""
    def blocked(xy: np.ndarray) -> np.ndarray:
        outside, _, near = _known_limits(ctx, xy, altitude)
        return outside | near
    return blocked


def grid_cell(grid, xy) -> tuple[int, int]:
    """The grid cell of the world point ``xy``, clipped into the grid."""
    rc = grid.world_to_cell(np.asarray(xy, float))
    return int(np.clip(rc[0], 0, grid.shape[0] - 1)), int(np.clip(rc[1], 0, grid.shape[1] - 1))


def astar_path(ctx: ToolContext, start_xy, goal_xy, altitude: float) -> np.ndarray | None:
    """A* on the obstacle map -> (K, 3) world waypoints, or None. It goes round gaps the NMPC may stall in
    (``nmpc_squeezed``) when it can, and through them when there is no other way."""
    from planners.topview import simplify_polyline

    cells, grid = _astar_cells(ctx, start_xy, goal_xy, altitude, True)
    if cells is None:
        cells, grid = _astar_cells(ctx, start_xy, goal_xy, altitude, False)
    if cells is None:
        return None
    cells = simplify_polyline(cells.astype(float), 0.7)
    xy = grid.cell_to_world(cells)
    xy[0], xy[-1] = start_xy, goal_xy
    return np.column_stack([xy, np.full(len(xy), altitude)])


def _astar_cells(ctx: ToolContext, start_xy, goal_xy, altitude: float, avoid_squeezes: bool):
    """(A* cells or None, the grid) on the obstacle map, optionally with the squeezed cells blocked (the start
    and goal cells stay as they are: the drone is there, and the goal's own standoff rules apply to it)."""
    inflate, res = ctx.config.obstacle_inflation_m, ctx.config.grid_resolution_m
    grid = ctx.obstacle_map.grid(altitude, inflate, res)
    s, g = grid_cell(grid, start_xy), grid_cell(grid, goal_xy)
    free = free_with_start(grid, s)
    if avoid_squeezes:
        keep = free[s], free[g]
        # the squeezed cells depend on the map and the altitude only: computed once, not per path checked (a
        # relay search checks up to 200 links)
        squeezed = ctx.obstacle_map.cached(("nmpc_squeezed", round(altitude, 3), round(inflate, 3), round(res, 3)),
                                           lambda: _squeezed_cells(ctx, grid, altitude))
        free[squeezed] = False
        free[s], free[g] = keep
    clearance_cells = grid.clearance_m / grid.resolution_m
    return astar(free, s, g, clearance=clearance_cells, clearance_weight=2.0, clearance_scale=4.0), grid


def _squeezed_cells(ctx: ToolContext, grid, altitude: float) -> np.ndarray:
    """(H, W) bool over ``grid``: the cells whose centres ``nmpc_squeezed`` flags."""
    rr, cc = np.mgrid[0:grid.shape[0], 0:grid.shape[1]]
    return nmpc_squeezed(ctx, grid.cell_to_world(np.stack([rr.ravel(), cc.ravel()], 1)), altitude).reshape(grid.shape)


def free_with_start(grid, s: tuple[int, int], rescue_cells: int = 4) -> np.ndarray:
    """The grid's free cells, with a start cell that sits on an inflated margin (the take-off pad beside a wall,
    a drone pushed to the geofence's edge) freed, and the cells within ``rescue_cells`` of it that are more than
    0.12 m from any obstacle, so a search can leave it. ``astar_path`` and ``astar_length`` both use it: a plan
    that the reachability check refuses could otherwise have been flown, and the other way round."""
    free = grid.free.copy()
    if not free[s]:
        r = rescue_cells
        win = (slice(max(0, s[0] - r), s[0] + r + 1), slice(max(0, s[1] - r), s[1] + r + 1))
        free[win] |= grid.clearance_m[win] > 0.12
        free[s] = True
    return free


def astar_length(grid, a_xy, b_xy) -> float:
    """A* path length [m] between two world points on the grid (inf if unreachable)."""
    s, g = grid_cell(grid, a_xy), grid_cell(grid, b_xy)
    cells = astar(free_with_start(grid, s), s, g)
    return path_length(cells, grid.resolution_m)
