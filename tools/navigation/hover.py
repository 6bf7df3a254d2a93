"""Hover points beside obstacles: where a leg's goal goes when its target stands in the flight band.

A target inside an inflated obstacle gets a standoff point beside it (``standoff_point``); a goal inside the
onboard NMPC's obstacle cylinders (which cover a little free floor beside a box) is moved just outside them
(``outside_nmpc_cylinders``, ``nearest_outside_cylinders``): the NMPC cannot settle there and the leg would stall.
"""

from __future__ import annotations

import math

import numpy as np

from tools.context import ToolContext
from tools.navigation.visibility import fpv_sees_goal, top_view_free_xy, top_view_gap_m

NMPC_GOAL_MARGIN_M = 0.05      # a goal keeps this much beyond the NMPC's safe radius of a neighbouring obstacle
# a hover point must be this much nearer its target's footprint than any other obstacle's: anyone watching (the
# person, the benchmark's judge, the leg monitor) must be able to tell which object the drone went to. 0.05 let a
# standoff beside a tall drawer sit 0.41 m from it and 0.48 m from a box (generated scenarios); the scenario judge
# tolerates 0.15 m, so a margin above that leaves no doubt
STANDOFF_SLACK_M = 0.16
STANDOFF_REACH_M = 1.2         # a standoff lies at most this far from its target
# a standoff outside the top camera's view costs this much extra distance: the top-view planner cannot plan to
# it, and the FPV one only if its floor point is in view (targets at the arena's edge) ...
OFF_TOP_VIEW_PENALTY_M = 0.3
# ... plus this much per metre outside: the top-view planner needs a straight relay link that long (none beyond
# ``visibility.RELAY_MAX_M``), and the farther out, the likelier the target itself blocks it
OFF_TOP_VIEW_PER_M = 1.0
# outside the top view, a hover point the FPV camera sees may need this much more relay link than the shortest:
# the next leg starts there (scenario 3's vacuum cleaner: the FPV-visible corner left the next leg to A*)
RELAY_SLACK_M = 0.1
FPV_SIGHT_CHECKS = 300         # hover points tested for the FPV camera's sight, best-scored first (each walks a ray)


def nearest_free(grid, xy, min_clearance: float | None = None, prefer_xy=None) -> np.ndarray | None:
    """Nearest world point to ``xy`` whose cell has clearance >= ``min_clearance`` (default: free)."""
    ok = grid.free if min_clearance is None else grid.clearance_m >= min_clearance
    if not ok.any():
        return None
    rr, cc = np.nonzero(ok)
    pts = grid.cell_to_world(np.stack([rr, cc], 1))
    d = np.hypot(pts[:, 0] - xy[0], pts[:, 1] - xy[1])
    if prefer_xy is not None:
        d = d + 0.05 * np.hypot(pts[:, 0] - prefer_xy[0], pts[:, 1] - prefer_xy[1])
    return pts[int(np.argmin(d))]


def hover_margin(ctx: ToolContext, pts, target_xy) -> np.ndarray:
    """(N,) how much nearer [m] world points (N, 2) stand to the footprint of the obstacle at ``target_xy`` (or
    to ``target_xy`` itself when no obstacle stands there) than to any other obstacle's; inf without others."""
    pts = np.atleast_2d(np.asarray(pts, float))
    foot = ctx.obstacle_map.footprint_distances(pts)
    if foot.shape[1] < 2:
        return np.full(len(pts), np.inf)
    t = np.asarray(target_xy, float)[:2]
    at_target = ctx.obstacle_map.footprint_distances(t[None])[0]
    own = int(np.argmin(at_target))
    if at_target[own] > 0.05:  # the target stands at no obstacle (a pad, a low object off the map): any point
        others = foot
        own_d = np.hypot(pts[:, 0] - t[0], pts[:, 1] - t[1])
    else:
        others = np.delete(foot, own, axis=1)
        own_d = foot[:, own]
    return others.min(axis=1) - own_d


def unambiguous(ctx: ToolContext, pts, target_xy) -> np.ndarray:
    """(N,) bool: which world points stand ``STANDOFF_SLACK_M`` nearer their target than any other obstacle."""
    return hover_margin(ctx, pts, target_xy) >= STANDOFF_SLACK_M


def standoff_point(ctx: ToolContext, grid, target_xy, altitude: float, drone_xy,
                   view: str | None = None) -> np.ndarray | None:
    """Where to hover beside a target that stands in the flight band: the point nearest the target (a little
    towards the drone) that keeps ``obstacle_inflation_m + standoff_m`` from every obstacle, is free on the
    flight grid and inside the geofence, and stands nearer the target's footprint than any other obstacle's
    (low ones included: a goal over a bin beside the vacuum cleaner is the bin's to anyone watching) by
    ``STANDOFF_SLACK_M`` (``unambiguous``; when none is, the clearest of those nearer it than anything else). The
    arena's edge needs only the grid's margin, not the standoff (it is not an obstacle). None if no point
    qualifies within ``STANDOFF_REACH_M``.

    Of those, one a planner can plan to (``view``: the leg's own): a point inside the top view — for an FPV leg
    best one the FPV camera also sees from where the drone is (``visibility.fpv_sees_goal``: in its image, not
    behind the target or anything else) — else the nearest to the top view (``OFF_TOP_VIEW_PENALTY_M``,
    ``OFF_TOP_VIEW_PER_M``: a short relay link), one the FPV camera sees when its link is at most
    ``RELAY_SLACK_M`` longer (the FPV planner can fly the leg: ``planning.view_for_hover_point``).
    ``view=None``: the nearest to the top view only."""
    cfg, arena = ctx.config, ctx.arena
    wide = ctx.obstacle_map.grid(altitude, cfg.obstacle_inflation_m, cfg.grid_resolution_m, beyond_m=0.5)
    rr, cc = np.nonzero(wide.clearance_m >= cfg.obstacle_inflation_m + cfg.standoff_m)
    pts = wide.cell_to_world(np.stack([rr, cc], 1))
    t = np.asarray(target_xy, float)
    d_t = np.hypot(pts[:, 0] - t[0], pts[:, 1] - t[1])
    keep = (d_t <= STANDOFF_REACH_M) & arena.contains_xy(pts[:, 0], pts[:, 1], cfg.geofence_margin_m)
    pts, d_t = pts[keep], d_t[keep]
    if len(pts):
        free = grid.is_free_xy(pts)
        pts, d_t = pts[free], d_t[free]
    if not len(pts):
        return None
    margin = hover_margin(ctx, pts, t)
    clear = margin >= STANDOFF_SLACK_M
    if not clear.any():
        # cramped (a target in a corner between low boxes): the clearest points there are, if nearer the target
        # than anything else at all; ``hover_goal`` warns that the hover point is not clearly the target's
        clear = (margin > 0) & (margin >= margin.max() - 0.05)
    pts, d_t = pts[clear], d_t[clear]
    if not len(pts):
        return None
    gap = top_view_gap_m(ctx.observation.top_camera, pts, top_view_free_xy(ctx, altitude))  # the relay's link
    near = d_t + 0.05 * np.hypot(pts[:, 0] - drone_xy[0], pts[:, 1] - drone_xy[1])
    order = np.argsort(near + OFF_TOP_VIEW_PENALTY_M * (gap > 0) + OFF_TOP_VIEW_PER_M * np.minimum(gap, 10.0))
    if view is None:
        return pts[order[0]]
    in_top = [i for i in order if gap[i] == 0.0]

    def first_fpv_sees(idx):
        return next((pts[i] for i in idx[:FPV_SIGHT_CHECKS] if fpv_sees_goal(ctx, pts[i])), None)
    # a point inside the top view before one only the FPV camera sees, for an FPV leg too: the next leg starts
    # there, and the top-view planner cannot start outside its view (an FPV leg to the corner behind scenario 3's
    # vacuum cleaner left the next, top-view leg to the A* fallback)
    choice = first_fpv_sees(in_top) if view == "fpv" else None
    if choice is None and in_top:
        choice = pts[in_top[0]]
    if choice is None:  # none inside: one the FPV camera sees, if its relay link is no longer than the shortest's
        choice = first_fpv_sees([i for i in order if gap[i] <= gap[order[0]] + RELAY_SLACK_M])
    return pts[order[0]] if choice is None else choice


def outside_nmpc_cylinders(ctx: ToolContext, xy, altitude: float, target_xy=None) -> np.ndarray:
    """``xy`` pushed radially out of the onboard NMPC's obstacle cylinders (radius + the NMPC's own inflation)
    that reach the flight altitude. The cylinders cover floor beside an obstacle that the footprint grid calls
    free; the NMPC cannot settle on a goal inside one and the leg stalls short of the goal, so such a goal
    becomes a standoff just outside. The target's own cylinders (those of the obstacle one of whose circles
    contains ``target_xy``) are left out: its footprint standoff already keeps the goal beside it, and pushing
    farther would move the goal off the target (towards its neighbours)."""
    try:
        from control.obstacles import ObstacleCostConfig
        occ = ObstacleCostConfig()
        inflation, m_z = float(occ.inflation), float(occ.m_z)
    except ImportError:  # pragma: no cover - the control package is part of the system
        inflation, m_z = 0.30, 0.25
    p = np.asarray(xy, float).copy()
    groups = ctx.obstacle_map.cylinder_groups()
    if target_xy is not None:  # the target itself: every cylinder of an obstacle one of whose cylinders holds it
        groups = [g for g in groups if not any(math.hypot(target_xy[0] - cx, target_xy[1] - cy) < r
                                               for cx, cy, r, _ in g)]
    cylinders = [c for g in groups for c in g]
    for _ in range(4):  # a few passes: pushing out of one cylinder may enter another
        moved = False
        for cx, cy, r, h in cylinders:
            if h + m_z < altitude - 0.1:
                continue  # the NMPC's vertical activation is off at flight altitude
            d = np.array([p[0] - cx, p[1] - cy])
            n = float(np.hypot(*d))
            need = r + inflation + NMPC_GOAL_MARGIN_M
            if n < need:
                u = d / n if n > 1e-6 else np.array([0.0, -1.0])
                p = np.array([cx, cy]) + u * need
                moved = True
        if not moved:
            break
    return p


def nearest_outside_cylinders(ctx: ToolContext, grid, target_xy, altitude: float, fallback) -> np.ndarray:
    """Nearest free grid point to ``target_xy`` that ``outside_nmpc_cylinders`` leaves in place and that is
    ``unambiguous`` (pushing out of a neighbour's cylinders must not slide the goal beside another object);
    ``fallback`` when none is within 1 m."""
    rr, cc = np.nonzero(grid.free)
    pts = grid.cell_to_world(np.stack([rr, cc], 1))
    pts = pts[unambiguous(ctx, pts, target_xy)]
    d = np.hypot(pts[:, 0] - target_xy[0], pts[:, 1] - target_xy[1])
    for i in np.argsort(d)[:4000]:
        if d[i] > 1.0:
            break
        p = pts[i]
        if np.hypot(*(outside_nmpc_cylinders(ctx, p, altitude, target_xy=target_xy) - p)) < 1e-6:
            return np.asarray(p, float)
    return np.asarray(fallback, float)
