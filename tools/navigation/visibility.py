"""What a camera shows: the FPV camera now or after a turn in place, the top-view planner's coverage, and
vantage points from which a camera at flight altitude sees a point past the known obstacles.

The fixed top camera covers only the middle of the arena (2 x 2 m of 3 x 3 m), and each diffusion planner plans
only to goals its camera shows, so these checks decide which planner plans a leg and where the drone must go or
face first.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from tools.context import ToolContext

RELAY_MAX_M = 0.6          # a start or goal this far outside the top view is linked to a relay point inside it
TOP_ENTRY_MARGIN_PX = 4.0  # relay points lie this far inside the top image (in 64-px units)
OUTSIDE_TOP_VIEW = "is outside the top camera's view"  # after "start" / "goal"
VANTAGE_OFF_OBJECTS_M = 0.2  # a vantage point keeps this far from every object's footprint


def wrap_angle(a: float) -> float:
    """``a`` [rad] wrapped to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def heading_to(ctx: ToolContext, target_xy) -> float:
    """The heading [rad] from the drone to the floor point ``target_xy``."""
    p = ctx.drone_state().position
    return math.atan2(float(target_xy[1]) - p[1], float(target_xy[0]) - p[0])


def fpv_sees_floor_point(ctx: ToolContext, xy, *, margin_px: float = 2.0, after_facing: bool = False) -> bool:
    """Whether the floor point ``xy`` projects inside the current FPV image (``margin_px`` from its border).

    after_facing: whether it would once the drone turned in place to face it (``flight.face_point``): the camera
    turned about the vertical through the drone. False for a point in the blind zone under the camera (nearer
    than the image's lowest floor row, ~0.7 m at flight altitude), which no turn brings into view."""
    cam = ctx.observation.fpv_camera
    if after_facing:
        p = np.asarray(ctx.drone_state().position, float)
        turn = wrap_angle(heading_to(ctx, xy) - ctx.drone_state().yaw)
        c, s = math.cos(turn), math.sin(turn)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        pivot = np.array([p[0], p[1], 0.0])
        cam = replace(cam, R_wc=Rz @ cam.R_wc, t_wc=pivot + Rz @ (np.asarray(cam.t_wc, float) - pivot))
    px, depth = cam.project(np.array([[float(xy[0]), float(xy[1]), 0.0]]))
    r, c = px[0]
    return bool(depth[0] > 0 and margin_px <= r <= cam.height - 1 - margin_px
                and margin_px <= c <= cam.width - 1 - margin_px)


def fpv_sees_goal(ctx: ToolContext, xy) -> bool:
    """Whether the FPV planner could plan to the floor point ``xy`` from where the drone is: the point is in the FPV
    image once the drone faces it (``fpv_sees_floor_point``) and no known obstacle hides it from the camera
    (what stands at the point itself does not count, as in the planner's own check)."""
    from planners.fpv import GOAL_OWN_OCCLUDER_M

    if not fpv_sees_floor_point(ctx, xy, after_facing=True):
        return False
    eye = np.asarray(ctx.observation.fpv_camera.t_wc, float)
    return not ctx.obstacle_map.blocks_sight(eye, (float(xy[0]), float(xy[1]), 0.0), spare_m=GOAL_OWN_OCCLUDER_M)


def top_view_gap_m(cam, pts: np.ndarray, free_xy: np.ndarray | None = None) -> np.ndarray:
    """(N,) distance [m] from floor points (N, 2) to the floor the top-view planner can plan to with camera
    ``cam`` (its image, ``TOP_ENTRY_MARGIN_PX`` off the border): 0 inside, about the straight relay link a point
    outside needs; inf behind the camera.

    free_xy: the floor points of the image's free pixels there (``top_view_free_xy``). A relay point must be one
    of them, so a point outside is measured to the nearest (inf when there is none); without them, to the
    image's inner part, free or not (a lower bound that an obstacle at the border makes too short)."""
    pts = np.atleast_2d(np.asarray(pts, float))
    px, depth = cam.project(np.column_stack([pts, np.zeros(len(pts))]))
    m = TOP_ENTRY_MARGIN_PX * cam.width / 64.0
    inner = np.column_stack([np.clip(px[:, 0], m, cam.height - 1 - m), np.clip(px[:, 1], m, cam.width - 1 - m)])
    inside = (inner == px).all(axis=1)
    gap = np.hypot(*(cam.pixel_to_plane(inner, 0.0)[:, :2] - pts).T)
    if free_xy is not None and (~inside).any():
        out = np.flatnonzero(~inside)
        gap[out] = cKDTree(free_xy).query(pts[out])[0] if len(free_xy) else np.inf
    gap[inside] = 0.0
    return np.where(depth > 0, gap, np.inf)


def _top_image(ctx: ToolContext, altitude: float, size: int):
    """(the top camera at ``size`` px, the cache key of what is derived from it at ``altitude``)."""
    cam = ctx.observation.top_camera.resized(size, size)
    pose = (np.asarray(cam.R_wc, float).tobytes(), np.asarray(cam.t_wc, float).tobytes(), cam.fx, cam.fy, cam.cx,
            cam.cy)
    return cam, (size, round(altitude, 3), round(float(ctx.config.obstacle_inflation_m), 3), *pose)


def top_view_occupancy(ctx: ToolContext, altitude: float, size: int = 64) -> np.ndarray:
    """(size, size) bool: the top-view planner's occupancy of the ``size``-px top image at ``altitude`` (known
    obstacles inflated by ``obstacle_inflation_m``, ``world.occupancy.image_occupancy``), read-only. Computed once
    per map, camera and altitude."""
    from world.occupancy import image_occupancy

    cam, key = _top_image(ctx, altitude, size)

    def build():
        occ = image_occupancy(ctx.obstacle_map.scene_for_planning(), cam, z_flight=altitude,
                              inflate_m=ctx.config.obstacle_inflation_m)
        occ.setflags(write=False)  # shared by every caller
        return occ
    return ctx.obstacle_map.cached(("top_view_occupancy", *key), build)


def top_view_free_px(ctx: ToolContext, altitude: float, size: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """((K, 2) pixels (row, col), (K, 2) their floor points [m]) of the ``size``-px top image that are free in
    ``top_view_occupancy`` and ``TOP_ENTRY_MARGIN_PX`` off its border, in row-major order: where a relay point for
    a start or goal outside the view can lie (``legs._relay_px`` picks among them). Computed once per map, camera
    and altitude."""
    cam, key = _top_image(ctx, altitude, size)

    def build():
        occ = top_view_occupancy(ctx, altitude, size)
        m = int(math.ceil(TOP_ENTRY_MARGIN_PX * size / 64.0))
        rr, cc = np.nonzero(~occ[m:size - m, m:size - m])
        px = np.stack([rr + m, cc + m], 1).astype(float)
        return px, cam.pixel_to_plane(px, 0.0)[:, :2]
    return ctx.obstacle_map.cached(("top_view_free_px", *key), build)


def top_view_free_xy(ctx: ToolContext, altitude: float, size: int = 64) -> np.ndarray:
    """(K, 2) floor points [m] of ``top_view_free_px``: what ``top_view_gap_m`` measures a point outside to."""
    return top_view_free_px(ctx, altitude, size)[1]


def in_top_view(cam, pts: np.ndarray) -> np.ndarray:
    """(N,) bool: floor points (N, 2) the top-view planner can plan to with camera ``cam`` (inside its image,
    ``TOP_ENTRY_MARGIN_PX`` off the border)."""
    return top_view_gap_m(cam, pts) == 0.0


def top_view_entry(obs, start_xy, goal_xy, size: int):
    """Where a leg enters and leaves the top-view planner's ``size``-px image: (start/goal pixels (2, 2),
    (start outside, goal outside), None), or (None, (False, False), why the top camera cannot plan this leg).

    A start or goal outside the image but within ``RELAY_MAX_M`` of its inner part (``TOP_ENTRY_MARGIN_PX`` off
    the border: the planner is poor at the very border) is planned through a relay point inside, linked to it
    by a straight, collision-checked segment (``legs``); its pixel here is the nearest inner pixel."""
    cam = obs.top_camera.resized(size, size)
    pts = np.array([np.asarray(start_xy, float)[:2], np.asarray(goal_xy, float)[:2]])
    px, depth = cam.project(np.column_stack([pts, np.zeros(2)]))
    gap = top_view_gap_m(cam, pts)  # inf behind the camera
    m = TOP_ENTRY_MARGIN_PX * size / 64.0
    outside = []
    for i, name in enumerate(("start", "goal")):
        if cam.in_image(px[i:i + 1], depth[i:i + 1]).all():
            outside.append(False)
            continue
        if gap[i] > RELAY_MAX_M:
            return None, (False, False), f"{name} {OUTSIDE_TOP_VIEW}"
        px[i] = np.clip(px[i], m, size - 1.0 - m)  # the nearest inner pixel
        outside.append(True)
    return px, (outside[0], outside[1]), None


def top_view_problem(ctx: ToolContext, start_xy, goal_xy) -> str | None:
    """None when the top-view planner can plan from ``start_xy`` to ``goal_xy`` in the current top image (through
    relay points, see ``top_view_entry``), else why not."""
    # coverage does not depend on the resolution (the entry margin scales with it), so no planner is loaded
    return top_view_entry(ctx.observation, start_xy, goal_xy, 64)[2]


def vantage_point(ctx: ToolContext, start_xy, target, altitude: float, *, range_m: tuple[float, float],
                  min_move_m: float = 0.0, spare_m: float = 0.0) -> np.ndarray | None:
    """A free point (x, y) the top view shows (so the top-view planner can plan there), not over any object,
    ``range_m`` from the 3-D point ``target``, at least ``min_move_m`` from ``start_xy``, from which a camera at
    ``altitude`` sees ``target`` past every known obstacle (``ObstacleMap.blocks_sight`` with ``spare_m``) — the
    one that lengthens the straight route start -> point -> target least; None when no point qualifies."""
    cfg = ctx.config
    grid = ctx.obstacle_map.grid(altitude, cfg.obstacle_inflation_m, cfg.grid_resolution_m)
    rr, cc = np.nonzero(grid.clearance_m >= cfg.obstacle_inflation_m + cfg.standoff_m)
    pts = grid.cell_to_world(np.stack([rr, cc], 1))
    s, t = np.asarray(start_xy, float), np.asarray(target, float)
    d_target = np.hypot(*(pts - t[:2]).T)
    keep = (d_target >= range_m[0]) & (d_target <= range_m[1]) & (np.hypot(*(pts - s).T) >= min_move_m) & \
        ctx.arena.contains_xy(pts[:, 0], pts[:, 1], cfg.geofence_margin_m) & \
        in_top_view(ctx.observation.top_camera, pts)
    if keep.any():  # not over an object, low ones included (it would hide it from the top view)
        foot = ctx.obstacle_map.footprint_distances(pts[keep])
        keep[np.flatnonzero(keep)] = foot.min(axis=1) >= VANTAGE_OFF_OBJECTS_M if foot.shape[1] else True
    pts, d_target = pts[keep], d_target[keep]
    detour = np.hypot(*(pts - s).T) + d_target
    for i in np.argsort(detour)[:300]:
        if not ctx.obstacle_map.blocks_sight((*pts[i], altitude), t, spare_m=spare_m):
            return pts[i]
    return None
