"""Planning one leg: which view's diffusion planner plans it, relay points, the other planner, handover, A*.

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
(``plan_leg(alternate=True)``). ``handover_point`` picks where a leg neither planner can plan whole hands over
from the top view to the FPV.

Every planned path is then checked against the obstacle map (``paths.check_path``). If the diffusion planner
fails (no valid candidate, goal out of view, path check failed), A* on the obstacle map may fly the leg instead:
``fallback='astar'`` and ``planner_success=False`` — never counted as a planner success.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from tools.context import ToolContext
from tools.errors import ToolError
from tools.navigation.paths import (
    GOAL_TOLERANCE_M,
    astar_path,
    check_path,
    known_blocked,
    nmpc_squeezed,
    squeeze_problem,
)
from tools.navigation.visibility import (
    OUTSIDE_TOP_VIEW,
    RELAY_MAX_M,
    fpv_sees_floor_point,
    top_view_entry,
    top_view_free_px,
    top_view_occupancy,
    top_view_problem,
    vantage_point,
)
from tools.schemas import PLANNER_OF_VIEW, TrajectoryOutput
from world.geometry import path_length

DIFFUSION_PATH = "diffusion planner path"  # TrajectoryOutput.message of a diffusion path without notes
HANDOVER_RANGE_M = (1.0, 2.2)  # from a handover point the FPV planner plans to the goal (its blind zone: ~0.73 m)
HANDOVER_MIN_MOVE_M = 0.5


def first_clause(message: str) -> str:
    """The reason a planner message leads with, without its details: 'diffusion planner found no valid candidate
    (decode: ...); flying the A* fallback' -> 'diffusion planner found no valid candidate'."""
    return message.split(";")[0].split(" (")[0]


def planner_view(ctx: ToolContext, view: str, goal_xy, *, start_xy=None, can_turn: bool = False
                 ) -> tuple[str, str | None]:
    """The view whose diffusion planner should plan a ``view`` leg to ``goal_xy`` now, and why it is not the
    leg's own (None when it is).

    Each planner plans only to goals its camera sees: the top view covers the middle of the arena, the FPV camera
    the floor ahead beyond its blind zone (~0.7 m at flight altitude). A leg whose goal its own camera cannot
    show goes to the other planner when that camera can — the FPV one as it is, or after a turn to face the goal
    when the caller will turn the drone (``can_turn``). If neither can, the leg's own planner refuses and the A*
    fallback may fly it. Starts from the drone's position unless ``start_xy`` is given."""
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


def handover_point(ctx: ToolContext, start_xy, goal_xy, altitude: float) -> np.ndarray | None:
    """Where a leg that neither planner can plan whole hands over from the top view to the FPV (the paper's
    division of labour: the top view for long legs, the FPV for nearby targets): a ``vantage_point`` of the
    goal's floor point in the FPV planner's range (``HANDOVER_RANGE_M``) and ``HANDOVER_MIN_MOVE_M`` from the
    start (the planners have just failed from there)."""
    from planners.fpv import GOAL_OWN_OCCLUDER_M  # what stands at the goal does not hide it (as the planner)

    return vantage_point(ctx, start_xy, (*np.asarray(goal_xy, float)[:2], 0.0), altitude,
                         range_m=HANDOVER_RANGE_M, min_move_m=HANDOVER_MIN_MOVE_M, spare_m=GOAL_OWN_OCCLUDER_M)


def _relay_px(ctx: ToolContext, outside_xy, altitude: float, size: int, *, is_start: bool):
    """The pixel of the ``size``-px top image (off its border, free: ``top_view_free_px``) nearest the world point
    ``outside_xy`` whose straight link to it is flyable (``check_path``), within ``RELAY_MAX_M``; None if there is
    none. One in a gap the NMPC may stall in (``nmpc_squeezed``) only when no other qualifies: every path the
    planner draws to or from a relay there squeezes through that gap (scenario 3, a hover point past the vacuum
    cleaner)."""
    px, xy = top_view_free_px(ctx, altitude, size)
    if not len(px):
        return None
    far = np.asarray(outside_xy, float)
    d = np.hypot(*(xy - far).T)
    near = np.argsort(d)[:200]
    near = near[d[near] <= RELAY_MAX_M]
    squeezed = nmpc_squeezed(ctx, xy[near], altitude)
    for i in np.concatenate([near[~squeezed], near[squeezed]]):
        a, b = (far, xy[i]) if is_start else (xy[i], far)
        if check_path(ctx, np.array([[*a, altitude], [*b, altitude]]), b, altitude) is None:
            return px[i]
    return None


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
    occ = top_view_occupancy(ctx, altitude, size)
    notes = []
    for i, (name, xy) in enumerate((("start", start_xy), ("goal", goal_xy))):
        if outside[i]:
            relay = _relay_px(ctx, xy, altitude, size, is_start=i == 0)
            if relay is None:
                why = f"{name} {OUTSIDE_TOP_VIEW} and no free point inside it has a clear straight link to it"
                return None, why, None
            px[i] = relay
            link = float(np.hypot(*(cam.pixel_to_plane(relay[None], 0.0)[0, :2] - np.asarray(xy, float))))
            notes.append(f"the {name} lies outside the top view: {link:.2f} m straight link to it")
    # candidates through a gap the NMPC may stall in, where A* finds a way round, are rejected here: the
    # shortest other one is flown
    res = planner.plan(img, px[0], px[1], seed=seed, occupancy=occ,
                       check=lambda path_px: squeeze_problem(
                           ctx, planner.to_world(path_px, cam, z_flight=altitude), altitude) or "")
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


def _try_other_planner(ctx: ToolContext, view: str, start_xy, goal_xy, altitude: float, seed: int, why: str | None,
                       face_goal: Callable[[], bool] | None):
    """After ``view``'s planner found no flyable path: the other view's planner, if its camera shows the goal (the
    FPV camera possibly after ``face_goal``). (view, PlanResult, why, world path, note) of the one that planned,
    or (None, None, why both failed, None, "")."""
    other = "fpv" if view == "top" else "top"
    if other == "top":
        covers = top_view_problem(ctx, start_xy, goal_xy) is None
    else:
        covers = fpv_sees_floor_point(ctx, goal_xy) or (
            face_goal is not None and fpv_sees_floor_point(ctx, goal_xy, after_facing=True) and face_goal())
    if not covers:
        return None, None, why, None, ""
    res, why2, world = _diffusion(ctx, other, start_xy, goal_xy, altitude, seed)
    if world is None:
        return None, None, f"{why}; the {PLANNER_OF_VIEW[other]} planner then: {why2}", None, ""
    note = f"{why}; planned with the {PLANNER_OF_VIEW[other]} planner instead" + (f", {why2}" if why2 else "")
    return other, res, None, world, note


def _astar_output(ctx: ToolContext, view: str, start, goal_xy, altitude: float, why: str | None, path_px,
                  t0: float) -> TrajectoryOutput:
    """The A* fallback's plan (``planner_success=False``), or an empty one when A* finds no route either."""
    start_xy = start[:2]
    fb = astar_path(ctx, start_xy, goal_xy, altitude)
    msg = f"{why}; " if why else ""
    if fb is None:
        return TrajectoryOutput(view=view, planner=PLANNER_OF_VIEW[view], planner_success=False, path_px=path_px,
                                path_world=[], length_m=0.0, planning_time_s=round(time.perf_counter() - t0, 3),
                                message=msg + "A* fallback found no route either")
    if np.hypot(*(fb[0, :2] - start_xy)) > 1e-6:
        fb = np.vstack([[start_xy[0], start_xy[1], altitude], fb])
    return TrajectoryOutput(view=view, planner=PLANNER_OF_VIEW[view], planner_success=False, fallback="astar",
                            path_px=path_px, path_world=[tuple(map(float, p)) for p in fb],
                            length_m=round(path_length(fb), 3), planning_time_s=round(time.perf_counter() - t0, 3),
                            message=msg + "flying the A* fallback (recorded as a planner failure)")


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
        other, res2, why, world, note = _try_other_planner(ctx, view, start_xy, goal_xy, altitude, seed, why,
                                                           face_goal)
        if world is not None:
            view, res = other, res2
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
    return _astar_output(ctx, view, start, goal_xy, altitude, why, path_px, t0)
