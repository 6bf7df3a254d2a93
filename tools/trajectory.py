"""plan_trajectory: one leg's path from the current observation with that view's diffusion planner.

Top view: the planner runs on the top image resized to its input size, with the camera's intrinsics scaled to
match, and the known obstacle map as occupancy (candidates crossing it are rejected, as the planner allows);
its pixel path maps to the world through the floor-plane projection at flight altitude. A start or goal just
outside the top camera's coverage (the drone's pad is at its edge) is planned through a relay point inside
it, linked by a checked straight segment. FPV: the planner runs on the FPV RGB(-D) image of the drone's
current pose; the goal pixel is the goal's projection into that camera; its candidates must clear the
depth-sensed and the known obstacles.

A leg whose goal its own camera cannot show (outside the top view; in the FPV camera's blind zone under the
drone) is planned by the other view's planner when that camera can show it (``planner_view``), and a planner
that refuses or finds no flyable path hands the leg to the other one before any fallback
(``plan_leg(alternate=True)``).

``handover_point`` / ``vantage_point`` pick where a leg neither planner can plan whole hands over from the top
view to the FPV, and where ``look_towards(approach_m=...)`` looks from (``tools.execute``, ``tools.look``).

Every planned path is then checked against the obstacle map (clearance along the path, end near the goal,
inside the geofence).
If the diffusion planner fails (no valid candidate, goal out of view, path check failed), A* on the obstacle
map may fly the leg instead: ``fallback='astar'`` and ``planner_success=False`` — never counted as a planner
success.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from tools.context import ProgressFn, ToolContext
from tools.errors import InvalidRequest, ToolError
from tools.schemas import PLANNER_OF_VIEW, PlanTrajectoryInput, TrajectoryOutput
from world.geometry import densify, path_length

RELAY_MAX_M = 0.6          # a start or goal this far outside the top view is linked to a relay point inside it
TOP_ENTRY_MARGIN_PX = 4.0  # relay points lie this far inside the top image (in 64-px units)
OUTSIDE_TOP_VIEW = "is outside the top camera's view"  # after "start" / "goal"
DIFFUSION_PATH = "diffusion planner path"  # TrajectoryOutput.message of a diffusion path without notes
GOAL_TOLERANCE_M = 0.3     # the planned path must end this close to the goal
CLEARANCE_SLACK_M = 0.10   # a path may cut the inflated margin by this much (the NMPC keeps its own margin)
CHECK_STEP_M = 0.05        # spacing of the points a world path is checked at on the obstacle grid (its cell size)


def first_clause(message: str) -> str:
    """The reason a planner message leads with, without its details: 'diffusion planner found no valid candidate
    (decode: ...); flying the A* fallback' -> 'diffusion planner found no valid candidate'."""
    return message.split(";")[0].split(" (")[0]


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
    return None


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


def astar_path(ctx: ToolContext, start_xy, goal_xy, altitude: float) -> np.ndarray | None:
    """A* on the obstacle map -> (K, 3) world waypoints, or None."""
    from planners.topview import simplify_polyline
    from tools.mission import _cell
    from world.astar import astar

    grid = ctx.obstacle_map.grid(altitude, ctx.config.obstacle_inflation_m, ctx.config.grid_resolution_m)
    s, g = _cell(grid, start_xy), _cell(grid, goal_xy)
    free = grid.free.copy()
    # let the search leave a start that sits on the inflated margin (e.g. the take-off pad beside a wall)
    if not free[s]:
        r = 4
        free[max(0, s[0] - r):s[0] + r + 1, max(0, s[1] - r):s[1] + r + 1] |= grid.clearance_m[
            max(0, s[0] - r):s[0] + r + 1, max(0, s[1] - r):s[1] + r + 1] > 0.12
        free[s] = True
    clearance_cells = grid.clearance_m / grid.resolution_m
    cells = astar(free, s, g, clearance=clearance_cells, clearance_weight=2.0, clearance_scale=4.0)
    if cells is None:
        return None
    cells = simplify_polyline(cells.astype(float), 0.7)
    xy = grid.cell_to_world(cells)
    xy[0], xy[-1] = start_xy, goal_xy
    return np.column_stack([xy, np.full(len(xy), altitude)])


def top_view_gap_m(cam, pts: np.ndarray) -> np.ndarray:
    """(N,) distance [m] from floor points (N, 2) to the floor the top-view planner can plan to with camera
    ``cam`` (its image, ``TOP_ENTRY_MARGIN_PX`` off the border): 0 inside, about the straight relay link a point
    outside needs; inf behind the camera."""
    pts = np.atleast_2d(np.asarray(pts, float))
    px, depth = cam.project(np.column_stack([pts, np.zeros(len(pts))]))
    m = TOP_ENTRY_MARGIN_PX * cam.width / 64.0
    inner = np.column_stack([np.clip(px[:, 0], m, cam.height - 1 - m), np.clip(px[:, 1], m, cam.width - 1 - m)])
    gap = np.hypot(*(cam.pixel_to_plane(inner, 0.0)[:, :2] - pts).T)
    gap[(inner == px).all(axis=1)] = 0.0
    return np.where(depth > 0, gap, np.inf)


def in_top_view(cam, pts: np.ndarray) -> np.ndarray:
    """(N,) bool: floor points (N, 2) the top-view planner can plan to with camera ``cam`` (inside its image,
    ``TOP_ENTRY_MARGIN_PX`` off the border)."""
    return top_view_gap_m(cam, pts) == 0.0


HANDOVER_RANGE_M = (1.0, 2.2)  # from a handover point the FPV planner plans to the goal (its blind zone: ~0.73 m)
HANDOVER_MIN_MOVE_M = 0.5
VANTAGE_OFF_OBJECTS_M = 0.2  # a vantage point keeps this far from every object's footprint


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


def handover_point(ctx: ToolContext, start_xy, goal_xy, altitude: float) -> np.ndarray | None:
    """Where a leg that neither planner can plan whole hands over from the top view to the FPV (the paper's
    division of labour: the top view for long legs, the FPV for nearby targets): a ``vantage_point`` of the
    goal's floor point in the FPV planner's range (``HANDOVER_RANGE_M``) and ``HANDOVER_MIN_MOVE_M`` from the
    start (the planners have just failed from there)."""
    from planners.fpv import GOAL_OWN_OCCLUDER_M  # what stands at the goal does not hide it (as the planner)

    return vantage_point(ctx, start_xy, (*np.asarray(goal_xy, float)[:2], 0.0), altitude,
                         range_m=HANDOVER_RANGE_M, min_move_m=HANDOVER_MIN_MOVE_M, spare_m=GOAL_OWN_OCCLUDER_M)


def top_view_entry(obs, start_xy, goal_xy, size: int):
    """Where a leg enters and leaves the top-view planner's ``size``-px image: (start/goal pixels (2, 2),
    (start outside, goal outside), None), or (None, (False, False), why the top camera cannot plan this leg).

    A start or goal outside the image but within ``RELAY_MAX_M`` of its inner part (``TOP_ENTRY_MARGIN_PX`` off
    the border: the planner is poor at the very border) is planned through a relay point inside, linked to it
    by a straight, collision-checked segment (``_plan_top``); its pixel here is the nearest inner pixel."""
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


def _relay_px(ctx: ToolContext, cam, occ: np.ndarray, outside_xy, altitude: float, *, is_start: bool):
    """The pixel of the top image (off its border, free in ``occ``) nearest the world point ``outside_xy`` whose
    straight link to it is flyable (``check_path``), within ``RELAY_MAX_M``; None if there is none."""
    h, w = occ.shape
    m = int(math.ceil(TOP_ENTRY_MARGIN_PX * w / 64.0))
    rr, cc = np.mgrid[m:h - m, m:w - m]
    px = np.stack([rr.ravel(), cc.ravel()], 1)
    px = px[~occ[px[:, 0], px[:, 1]]].astype(float)
    if not len(px):
        return None
    xy = cam.pixel_to_plane(px, 0.0)[:, :2]
    far = np.asarray(outside_xy, float)
    d = np.hypot(*(xy - far).T)
    for i in np.argsort(d)[:200]:
        if d[i] > RELAY_MAX_M:
            break
        a, b = (far, xy[i]) if is_start else (xy[i], far)
        if check_path(ctx, np.array([[*a, altitude], [*b, altitude]]), b, altitude) is None:
            return px[i]
    return None


def top_view_problem(ctx: ToolContext, start_xy, goal_xy) -> str | None:
    """None when the top-view planner can plan from ``start_xy`` to ``goal_xy`` in the current top image (through
    relay points, see ``top_view_entry``), else why not."""
    # coverage does not depend on the resolution (the entry margin scales with it), so no planner is loaded
    return top_view_entry(ctx.observation, start_xy, goal_xy, 64)[2]


def planner_view(ctx: ToolContext, view: str, goal_xy, *, start_xy=None, can_turn: bool = False
                 ) -> tuple[str, str | None]:
    """The view whose diffusion planner should plan a ``view`` leg to ``goal_xy`` now, and why it is not the
    leg's own (None when it is).

    Each planner plans only to goals its camera sees: the top view covers the middle of the arena, the FPV camera
    the floor ahead beyond its blind zone (~0.7 m at flight altitude). A leg whose goal its own camera cannot
    show goes to the other planner when that camera can — the FPV one as it is, or after a turn to face the goal
    when the caller will turn the drone (``can_turn``). If neither can, the leg's own planner refuses and the A*
    fallback may fly it. Starts from the drone's position unless ``start_xy`` is given."""
    from tools.look import fpv_sees_floor_point

    if start_xy is None:
        start_xy = ctx.drone_state().position[:2]
    # a goal just outside the top view goes to the FPV planner if it sees it (all of the path diffusion-planned),
    # else stays with the top view's relay (see top_view_entry)
    _, outside, top_problem = top_view_entry(ctx.observation, start_xy, goal_xy, 64)
    if view == "top" and (top_problem or outside[1]) and fpv_sees_floor_point(ctx, goal_xy, after_facing=can_turn):
        return "fpv", f"{top_problem or 'goal ' + OUTSIDE_TOP_VIEW}; planning with the FPV planner"
    if view == "fpv" and top_problem is None and not fpv_sees_floor_point(ctx, goal_xy, after_facing=True):
        d = float(np.hypot(*(np.asarray(goal_xy, float) - np.asarray(start_xy, float))))
        return "top", (f"the goal ({d:.2f} m away) is in the FPV camera's blind zone; planning with the top-view "
                       "planner")
    return view, None


def _plan_top(ctx: ToolContext, obs, start_xy, goal_xy, altitude, seed):
    planner = ctx.planner("topview")
    import cv2

    size = int(getattr(planner, "size", obs.top_rgb.shape[0]))
    cam = obs.top_camera.resized(size, size)
    img = obs.top_rgb if obs.top_rgb.shape[:2] == (size, size) else cv2.resize(obs.top_rgb, (size, size),
                                                                               interpolation=cv2.INTER_AREA)
    px, outside, why = top_view_entry(obs, start_xy, goal_xy, size)
    if why:
        return None, why, None
    from world.occupancy import image_occupancy

    occ = image_occupancy(ctx.obstacle_map.scene_for_planning(), cam, z_flight=altitude,
                          inflate_m=ctx.config.obstacle_inflation_m)
    notes = []
    for i, (name, xy) in enumerate((("start", start_xy), ("goal", goal_xy))):
        if outside[i]:
            relay = _relay_px(ctx, cam, occ, xy, altitude, is_start=i == 0)
            if relay is None:
                why = f"{name} {OUTSIDE_TOP_VIEW} and no free point inside it has a clear straight link to it"
                return None, why, None
            px[i] = relay
            link = float(np.hypot(*(cam.pixel_to_plane(relay[None], 0.0)[0, :2] - np.asarray(xy, float))))
            notes.append(f"the {name} lies outside the top view: {link:.2f} m straight link to it")
    res = planner.plan(img, px[0], px[1], seed=seed, occupancy=occ)
    if not res.success:
        reasons = sorted({c.reason for c in res.candidates if c.reason})
        return res, "diffusion planner found no valid candidate (" + "; ".join(reasons[:3]) + ")", None
    world = planner.to_world(res.path_px, cam, z_flight=altitude)
    if outside[0]:
        world = np.vstack([[start_xy[0], start_xy[1], altitude], world])
    if outside[1]:
        world = np.vstack([world, [goal_xy[0], goal_xy[1], altitude]])
    return res, "; ".join(notes) or None, world


def _plan_fpv(ctx: ToolContext, obs, start_xy, goal_xy, altitude, seed):
    """``planners.fpv.FPVPlanner.plan_world(rgb, depth, camera, goal_xy, position=, z_flight=, seed=)``."""
    planner = ctx.planner("fpv")
    position = np.asarray(getattr(obs, "drone_position", obs.fpv_camera.t_wc), float)
    if np.hypot(*(position[:2] - np.asarray(start_xy))) > 0.3:
        return None, "the FPV planner plans from the drone's current pose only", None
    try:
        res, world = planner.plan_world(obs.fpv_rgb, obs.fpv_depth, obs.fpv_camera, tuple(goal_xy),
                                        position=position, z_flight=altitude, seed=seed,
                                        known_check=lambda w: check_path(ctx, w, goal_xy, altitude) or "",
                                        known_blocked=known_blocked(ctx, altitude))
    except ValueError as e:  # PlannerInputError: goal not in view, bad input
        return None, f"FPV planner refused the leg: {e}", None
    if not res.success:
        reasons = sorted({c.reason for c in getattr(res, "candidates", []) if c.reason})
        return res, "diffusion planner found no valid candidate (" + "; ".join(reasons[:3]) + ")", None
    return res, None, np.asarray(world, float)


def _diffusion(ctx: ToolContext, view: str, start_xy, goal_xy, altitude: float, seed: int):
    """(PlanResult or None, why it failed — or, with a path, a note on it — or None, flyable world path or None)
    from ``view``'s planner. The path ends on the goal and has passed ``check_path``; a None PlanResult means the
    planner refused before sampling (goal not in its image, no weights)."""
    try:
        res, why, world = (_plan_top if view == "top" else _plan_fpv)(ctx, ctx.observation, start_xy, goal_xy,
                                                                      altitude, seed)
    except ToolError as e:
        return None, f"{e.message}", None
    except ValueError as e:  # planner input errors
        return None, f"planner input error: {e}", None
    if world is not None and len(world):
        end = float(np.hypot(*(np.asarray(world[-1][:2]) - goal_xy)))
        if 0.02 < end <= GOAL_TOLERANCE_M:
            # the planner ends near the goal pixel, not on it; the NMPC stops at the path's end, so without this
            # the drone would hover up to 0.3 m short of a 0.25 m reach tolerance and stall there
            world = np.vstack([world, [goal_xy[0], goal_xy[1], altitude]])
    if world is not None:
        problem = check_path(ctx, world, goal_xy, altitude)
        if problem:
            return res, f"diffusion path rejected: {problem}", None
    return res, why, world


def plan_leg(ctx: ToolContext, view: str, goal_world, *, start_world=None, seed: int = 0,
             allow_fallback: bool = True, alternate: bool = False,
             face_goal: Callable[[], bool] | None = None) -> TrajectoryOutput:
    """Plan one leg from the current observation (take one first with ``ctx.observe``).

    alternate: when ``view``'s planner yields no flyable path (it refused, e.g. the FPV camera shows the goal's
    floor point hidden behind something, or no candidate passed), the other view's diffusion planner tries
    before any A* fallback, if its camera shows the goal now — or, for the FPV one, once ``face_goal`` (turn
    the drone to the goal and observe again; True when the camera then faces it) has run; the output's
    ``view``/``planner`` say which one planned."""
    altitude = float(goal_world[2])
    start = np.asarray(start_world if start_world is not None else ctx.drone_state().position, float)
    start_xy, goal_xy = start[:2], np.asarray(goal_world[:2], float)
    t0 = time.perf_counter()
    res, why, world = _diffusion(ctx, view, start_xy, goal_xy, altitude, seed)
    note = ""
    if alternate and world is None:
        from tools.look import fpv_sees_floor_point

        other = "fpv" if view == "top" else "top"
        if other == "top":
            covers = top_view_problem(ctx, start_xy, goal_xy) is None
        else:
            covers = fpv_sees_floor_point(ctx, goal_xy) or (
                face_goal is not None and fpv_sees_floor_point(ctx, goal_xy, after_facing=True) and face_goal())
        if covers:
            res2, why2, world2 = _diffusion(ctx, other, start_xy, goal_xy, altitude, seed)
            if world2 is not None:
                note = f"{why}; planned with the {PLANNER_OF_VIEW[other]} planner instead" + (f", {why2}" if why2
                                                                                              else "")
                view, res, why, world = other, res2, None, world2
            else:
                why = f"{why}; the {PLANNER_OF_VIEW[other]} planner then: {why2}"
    path_px = [] if res is None or not getattr(res, "success", False) else \
        [(float(r), float(c)) for r, c in np.asarray(res.path_px)]
    if world is not None:
        return TrajectoryOutput(view=view, planner=PLANNER_OF_VIEW[view], planner_success=True, path_px=path_px,
                                path_world=[tuple(map(float, p)) for p in world], length_m=round(path_length(world), 3),
                                planning_time_s=round(time.perf_counter() - t0, 3),
                                message=DIFFUSION_PATH + (f" ({note or why})" if note or why else ""))
    if not allow_fallback:
        return TrajectoryOutput(view=view, planner=PLANNER_OF_VIEW[view], planner_success=False, path_px=path_px,
                                path_world=[], length_m=0.0, planning_time_s=round(time.perf_counter() - t0, 3),
                                message=why or "planner failed")
    fb = astar_path(ctx, start_xy, goal_xy, altitude)
    msg = f"{why}; " if why else ""
    if fb is None:
        return TrajectoryOutput(view=view, planner=PLANNER_OF_VIEW[view], planner_success=False, path_px=path_px,
                                path_world=[], length_m=0.0, planning_time_s=round(time.perf_counter() - t0, 3),
                                message=msg + "A* fallback found no route either")
    if np.hypot(*(fb[0, :2] - start_xy)) > 1e-6 or abs(start[2] - altitude) > 0.05:
        fb = np.vstack([[start_xy[0], start_xy[1], altitude], fb]) if np.hypot(*(fb[0, :2] - start_xy)) > 1e-6 else fb
    return TrajectoryOutput(view=view, planner=PLANNER_OF_VIEW[view], planner_success=False, fallback="astar",
                            path_px=path_px, path_world=[tuple(map(float, p)) for p in fb],
                            length_m=round(path_length(fb), 3), planning_time_s=round(time.perf_counter() - t0, 3),
                            message=msg + "flying the A* fallback (recorded as a planner failure)")


def plan_trajectory(ctx: ToolContext, inp: PlanTrajectoryInput, progress: ProgressFn | None = None
                    ) -> TrajectoryOutput:
    if inp.plan_id is not None:
        stored = ctx.missions.get(inp.plan_id)
        legs = stored.plan.legs
        if inp.leg_index is None or not 0 <= inp.leg_index < len(legs):
            raise InvalidRequest(f"leg_index must be 0..{len(legs) - 1} for plan {inp.plan_id}",
                                 "pass the index of the leg to preview")
        leg = legs[inp.leg_index]
        start = inp.start_world
        if start is None and inp.leg_index > 0:
            start = legs[inp.leg_index - 1].goal_world
        view, goal = leg.view, leg.goal_world
    else:
        if inp.view is None or inp.goal_world is None:
            raise InvalidRequest("without a plan_id, give view and goal_world", "or pass plan_id and leg_index")
        view, goal, start = inp.view, inp.goal_world, inp.start_world
    ctx.observe(refresh=False)
    switch = None
    if inp.plan_id is not None:  # as execute_mission will plan it (without its turn: a preview does not fly)
        view, switch = planner_view(ctx, view, goal[:2], start_xy=None if start is None else start[:2])
    out = plan_leg(ctx, view, goal, start_world=start, seed=inp.seed, allow_fallback=True,
                   alternate=inp.plan_id is not None)
    return out.model_copy(update={"message": f"{switch}; {out.message}"}) if switch else out
