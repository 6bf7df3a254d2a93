"""``plan_mission``'s steps: ordered, validated navigation legs.

Each leg: target, view, planner, goal world point, tracked object. The target's world point is the tracked
object's pose when the grounding was associated with one (the paper: "once associated, the VICON-tracked target
is used for mission-state monitoring and target-completion verification"), else the projected point.

Steps (``plan``): 0. the flight altitude must be under the onboard geofence's ceiling; 1. resolve each target to
a view and a grounded candidate that is plausibly it (a cited grounding must be of the target's category), its
goal inside the geofence, beside its obstacle (``hover.standoff_point``) and outside the onboard NMPC's cylinders
of its neighbours; landings on free floor; 2. order (``ordering.leg_order``); 3. every leg reachable from the
previous goal (A* at flight altitude). A refused plan gets no plan_id and says why (:class:`Refusal`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drone_link.onboard.geofence import Geofence
from tools.context import ToolContext
from tools.errors import ToolError
from tools.navigation.hover import (
    nearest_free,
    nearest_outside_cylinders,
    outside_nmpc_cylinders,
    standoff_point,
    unambiguous,
)
from tools.navigation.ordering import asks_to_land, leg_order
from tools.navigation.paths import astar_length
from tools.navigation.perception import ground_view, not_found_error, other_view, phrase_category, plausible_candidates
from tools.navigation.view_choice import recommend, view_evidence
from tools.navigation.visibility import fpv_sees_goal, in_top_view, top_view_free_xy, top_view_gap_m
from tools.schemas import (
    PLANNER_OF_VIEW,
    GroundedCandidate,
    LegRequest,
    MissionLeg,
    PlanMissionInput,
    PlanMissionOutput,
    TrackedObjectInfo,
)

CHECKED_RETRY_THRESHOLD = 0.2  # a rejected grounding is replaced by a tracked-object match down to this score
LANDING_CHECK_Z_M = 0.05       # height at which a landing point must be free of obstacles [m]
GOAL_MOVED_M = 0.01            # a goal pushed farther than this was moved (a warning says so)


class Refusal(Exception):
    """The plan cannot be accepted; the message says why and what to try."""


@dataclass
class PlannedTarget:
    """One requested target on its way to a leg: what it was resolved to and where the drone will hover."""

    request: LegRequest
    view: str
    candidate: GroundedCandidate
    target: np.ndarray      # (3,) where the target is: its tracked pose, else the projected point [m]
    goal: np.ndarray        # (2,) where the drone goes [m]
    standoff: bool = False  # the goal was moved off the target
    land: bool = False


@dataclass
class MissionDraft:
    """What the steps share: the flight altitude, where the drone is, the flight grid, and what they found."""

    altitude: float
    drone_xy: np.ndarray
    grid: object  # world.occupancy.OccupancyGrid at the flight altitude
    tracked: dict[str, TrackedObjectInfo]
    targets: list[PlannedTarget] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def inside_fence(self, ctx: ToolContext, xy) -> bool:
        return bool(ctx.arena.contains_xy(float(xy[0]), float(xy[1]), ctx.config.geofence_margin_m))


def plan(ctx: ToolContext, inp: PlanMissionInput) -> PlanMissionOutput:
    """The validated plan (not yet stored: only accepted plans get a plan_id), or a refusal with the reason."""
    cfg = ctx.config
    altitude = inp.altitude_m or cfg.altitude_m
    try:
        check_altitude(ctx, altitude)
        ctx.observe(refresh=False)
        draft = MissionDraft(altitude=altitude, drone_xy=np.asarray(ctx.drone_state().position[:2], float),
                             grid=ctx.obstacle_map.grid(altitude, cfg.obstacle_inflation_m, cfg.grid_resolution_m),
                             tracked={o.id: o for o in ctx.tracked_objects()})
        resolve_targets(ctx, inp, draft)                                        # 1.
        mark_landings(ctx, inp, draft)
        t = draft.targets
        order, order_reason = leg_order(inp.order, inp.instruction, [p.request.target for p in t],  # 2.
                                        [p.view for p in t], [p.goal for p in t], [p.land for p in t],
                                        draft.grid, draft.drone_xy)
        legs = reachable_legs(draft, order)                                     # 3.
    except Refusal as e:
        return PlanMissionOutput(accepted=False, plan_id=None, legs=[], order_reason="", refusal=str(e))
    return PlanMissionOutput(accepted=True, plan_id=None, legs=legs, order_reason=order_reason,
                             warnings=draft.warnings)


# ---- 0. altitude ------------------------------------------------------------------------------------------------
def check_altitude(ctx: ToolContext, altitude: float) -> None:
    """Refuse a flight altitude the onboard geofence would refuse (above its ceiling), before the node does."""
    fence = Geofence.from_arena(ctx.arena, margin=ctx.config.geofence_margin_m)
    if altitude > fence.zmax:
        raise Refusal(f"the flight altitude {altitude:.2f} m is above the geofence ceiling {fence.zmax:.2f} m "
                      f"(the arena's {ctx.arena.ceiling:.2f} m ceiling less its margin); the onboard node would "
                      f"refuse every leg — fly at or below {fence.zmax:.2f} m")


# ---- 1. targets -------------------------------------------------------------------------------------------------
def resolve_targets(ctx: ToolContext, inp: PlanMissionInput, draft: MissionDraft) -> None:
    """Each requested target resolved to a view, a checked candidate, its point and the drone's goal beside it."""
    cfg = ctx.config
    for k, req in enumerate(inp.targets):
        try:
            view, cand = resolve(ctx, req, draft.warnings)
        except Refusal as e:
            raise Refusal(f"leg {k} ('{req.target}'): {e}") from e
        obj = draft.tracked.get(cand.tracked_object_id) if cand.tracked_object_id else None
        target = np.array(obj.position if obj is not None else cand.world, float)
        if obj is None:
            draft.warnings.append(f"'{req.target}' has no motion-capture object within {cfg.association_radius_m} m; "
                                  "its projected point is used for monitoring")
        if not draft.inside_fence(ctx, target):
            a = ctx.arena
            raise Refusal(f"leg {k} ('{req.target}'): its goal ({target[0]:.2f}, {target[1]:.2f}) m is outside the "
                          f"geofence (arena x [{a.xmin}, {a.xmax}], y [{a.ymin}, {a.ymax}] m less "
                          f"{cfg.geofence_margin_m} m); it cannot be flown to — pick another target or candidate")
        goal, standoff = hover_goal(ctx, draft, req, target, k, view)
        if standoff:
            view = view_for_hover_point(ctx, draft, req, view, goal)
        draft.targets.append(PlannedTarget(request=req, view=view, candidate=cand, target=target, goal=goal,
                                           standoff=standoff))


def hover_goal(ctx: ToolContext, draft: MissionDraft, req: LegRequest, target: np.ndarray,
               k: int, view: str | None = None) -> tuple[np.ndarray, bool]:
    """(where the drone hovers for ``target``, whether it was moved off it): a standoff beside a target that
    stands in the flight band, one the ``view`` leg's planner can plan to where there is one, then out of the
    NMPC's cylinders of its neighbours."""
    alt, grid = draft.altitude, draft.grid
    goal, standoff = target[:2].copy(), False
    if not grid.is_free_xy(goal[None])[0]:
        p = standoff_point(ctx, grid, goal, alt, draft.drone_xy, view=view)
        if p is None or not draft.inside_fence(ctx, p):
            raise Refusal(f"leg {k} ('{req.target}'): the target stands inside an obstacle at {alt:.1f} m and no "
                          "free standoff point nearer it than any other object exists nearby; move the clutter "
                          "beside it or fly a lower altitude")
        goal, standoff = np.asarray(p, float), True
        if not unambiguous(ctx, goal, target[:2])[0]:
            draft.warnings.append(f"'{req.target}': no free point beside it is clearly nearer it than the objects "
                                  f"around it; hovering at ({goal[0]:.2f}, {goal[1]:.2f}), the clearest there is")
    pushed = outside_nmpc_cylinders(ctx, goal, alt, target_xy=target[:2])
    if np.hypot(*(pushed - goal)) > GOAL_MOVED_M:
        # of the free points outside the neighbours' cylinders, the one nearest the target (a radial push
        # from a big neighbour can slide the goal along to another object)
        pushed = nearest_outside_cylinders(ctx, grid, target[:2], alt, pushed)
        if not grid.is_free_xy(pushed[None])[0] or not draft.inside_fence(ctx, pushed):
            # no free point just outside: keep the goal (the monitor replans if the leg stalls there)
            draft.warnings.append(f"'{req.target}': its goal lies inside the controller's safety radius of an "
                                  "obstacle and no free point outside it is near; the leg may stall short of it")
            pushed = goal
    if np.hypot(*(pushed - goal)) > GOAL_MOVED_M:
        draft.warnings.append(f"'{req.target}': goal moved {np.hypot(*(pushed - goal)):.2f} m to "
                              f"({pushed[0]:.2f}, {pushed[1]:.2f}), outside the controller's safety radius of an "
                              "obstacle")
        goal, standoff = pushed, True
    return goal, standoff


def view_for_hover_point(ctx: ToolContext, draft: MissionDraft, req: LegRequest, view: str, goal) -> str:
    """The view whose planner flies the leg to a standoff ``goal``: the leg's own when its camera shows the goal
    (top: inside the top view; FPV: seen from where the drone is), else the other one when that camera does —
    with a warning that says so — else the own one, warned that the leg needs a relay link or the A* fallback."""
    in_top = bool(in_top_view(ctx.observation.top_camera, np.asarray(goal, float)[None])[0])
    shows = {"top": in_top, "fpv": fpv_sees_goal(ctx, goal)}
    if shows[view]:
        return view
    where = f"({goal[0]:.2f}, {goal[1]:.2f})"
    own = "inside the top view" if view == "top" else "that the FPV camera sees from here"
    other = other_view(view)
    if shows[other]:
        draft.warnings.append(f"'{req.target}': no hover point beside it that is clearly its own lies {own}; "
                              f"hovering at {where}, planned by the {PLANNER_OF_VIEW[other]} planner")
        return other
    gap = float(top_view_gap_m(ctx.observation.top_camera, np.asarray(goal, float)[None],
                               top_view_free_xy(ctx, draft.altitude))[0])
    draft.warnings.append(f"'{req.target}': no hover point beside it that is clearly its own is shown by either "
                          f"camera; hovering at {where}, {gap:.2f} m outside the top view (a relay link if it is "
                          "short and clear, else the A* fallback)")
    return view


def resolve(ctx: ToolContext, req: LegRequest, warnings: list[str]) -> tuple[str, GroundedCandidate]:
    """(view, candidate) for one requested leg, checked to be the target; raises Refusal with a reason."""
    view, cand = _cited_grounding(ctx, req) if req.grounding_id is not None else _fresh_grounding(ctx, req)
    return _checked(ctx, req, view, cand, warnings)


def _cited_grounding(ctx: ToolContext, req: LegRequest) -> tuple[str, GroundedCandidate]:
    """The grounding the request cites, if it was made in the requested view and is of the target's category."""
    try:
        rec = ctx.grounding(req.grounding_id)
    except ToolError as e:
        raise Refusal(f"{e.message}; {e.hint}") from e
    if req.view is not None and req.view != rec.view:
        raise Refusal(f"grounding {req.grounding_id} was made in the {rec.view} view, not {req.view}; "
                      "ground the target in that view or drop the view")
    _, wanted, _ = phrase_category(ctx, req.target)
    got = rec.candidate.category
    if wanted and got and wanted != got:
        raise Refusal(f"grounding {req.grounding_id} is a detection of '{rec.candidate.phrase}' (a {got}), not of "
                      f"'{req.target}' (a {wanted}); ground '{req.target}' and pass one of its grounding ids")
    return rec.view, rec.candidate


def _fresh_grounding(ctx: ToolContext, req: LegRequest) -> tuple[str, GroundedCandidate]:
    """The best detection of the target now, in the requested view or the one view selection recommends."""
    view = req.view
    if view is None:
        gt, top = view_evidence(ctx, req.target, "top", None)
        if not gt.known:
            err = not_found_error(gt)
            raise Refusal(f"{err.message}; try: {err.hint}")
        _, fpv = view_evidence(ctx, req.target, "fpv", None)
        view, _ = recommend(top, fpv, ctx.config.fpv_range_m)
        if view is None:
            raise Refusal(f"'{req.target}' is not detected in either view; try: rephrase it or lower the threshold "
                          "(ground with threshold=0.2)")
    g = ground_view(ctx, req.target, view)
    if not g.candidates:
        err = not_found_error(g, other_view(view))
        raise Refusal(f"{err.message}; try: {err.hint}")
    return view, g.candidates[0]


def _checked(ctx: ToolContext, req: LegRequest, view: str, cand: GroundedCandidate,
             warnings: list[str]) -> tuple[str, GroundedCandidate]:
    """The candidate if it is plausibly the target, else the best one that is (same view, then the other one).

    Implausible (``perception.plausible_candidates``): the grounded point lies on a tracked object of another
    category (the box is on the wrong object), under the drone itself, or a tracked object of the right category
    exists among the detections and this one is not it. Refuses rather than fly to the wrong object."""
    cat = cand.category
    ok, dropped = plausible_candidates(ctx, [cand], cat)
    if ok and not (cat and cand.tracked_category != cat and _other_matches(ctx, req.target, view, cat)):
        return view, cand
    why = dropped[0] if dropped else f"{cand.grounding_id} is not the tracked {cat}"
    for v, thr in ((view, None), (other_view(view), None), (view, CHECKED_RETRY_THRESHOLD),
                   (other_view(view), CHECKED_RETRY_THRESHOLD)):
        g = ground_view(ctx, req.target, v, thr)
        good, _ = plausible_candidates(ctx, g.candidates, g.category)
        good = [c for c in good if not cat or c.tracked_category == cat] or \
            ([] if any(c.tracked_category == cat for c in g.candidates) else good)
        if good:
            found_at = f" (score {good[0].score:.2f}, found at threshold {thr})" if thr is not None else ""
            tracked = (f", associated with the tracked {cat} {good[0].tracked_object_id}"
                       if good[0].tracked_object_id else "")
            warnings.append(f"'{req.target}': the chosen detection was rejected ({why}); using {good[0].grounding_id} "
                            f"in the {v} view" + found_at + tracked)
            return v, good[0]
    raise Refusal(f"the detection of '{req.target}' is not a plausible {cat or 'target'} ({why}) and no other "
                  "detection in either view is; try: rephrase it, lower the threshold, or move the drone so the FPV "
                  "camera sees it")


def _other_matches(ctx: ToolContext, phrase: str, view: str, cat: str) -> bool:
    """Some detection of ``phrase`` in ``view`` is associated with a tracked object of ``cat``."""
    return any(c.tracked_category == cat for c in ground_view(ctx, phrase, view).candidates)


def mark_landings(ctx: ToolContext, inp: PlanMissionInput, draft: MissionDraft) -> None:
    """Which legs land (a landing site, ``action='land'``, or the last target of an instruction that says
    "land"), each on free floor: anything standing at the point (of any height) moves the landing beside it."""
    cfg = ctx.config
    targets = draft.targets
    for p in targets:
        p.land = p.request.action == "land" or (p.request.action == "auto" and p.candidate.category == "landing_site")
    if not any(p.land for p in targets) and asks_to_land(inp.instruction) and targets \
            and targets[-1].request.action == "auto":
        targets[-1].land = True  # "fly to the blue box and land": touch down at the last named target
    ground_grid = None
    for p in targets:
        if not p.land:
            continue
        ground_grid = ground_grid or ctx.obstacle_map.grid(LANDING_CHECK_Z_M, cfg.obstacle_inflation_m,
                                                           cfg.grid_resolution_m)
        if ground_grid.is_free_xy(p.goal[None])[0]:
            continue
        q = nearest_free(ground_grid, p.goal, cfg.obstacle_inflation_m + cfg.standoff_m, prefer_xy=draft.drone_xy)
        if q is None or not draft.inside_fence(ctx, q) or not draft.grid.is_free_xy(np.asarray(q, float)[None])[0]:
            raise Refusal(f"'{p.request.target}': there is no free floor to land on at or beside it")
        p.goal, p.standoff = np.asarray(q, float), True
        draft.warnings.append(f"'{p.request.target}': something stands at the landing point; landing beside it at "
                              f"({q[0]:.2f}, {q[1]:.2f})")


# ---- 3. reachability --------------------------------------------------------------------------------------------
def reachable_legs(draft: MissionDraft, order: list[int]) -> list[MissionLeg]:
    """The legs in ``order``, each checked reachable (A* at flight altitude) from the previous goal."""
    legs, here, alt = [], draft.drone_xy, draft.altitude
    for idx, i in enumerate(order):
        p = draft.targets[i]
        if not math.isfinite(astar_length(draft.grid, here, p.goal)):
            raise Refusal(f"leg {idx} ('{p.request.target}'): no collision-free route at {alt:.1f} m from "
                          f"({here[0]:.2f}, {here[1]:.2f}) to ({p.goal[0]:.2f}, {p.goal[1]:.2f})")
        c = p.candidate
        legs.append(MissionLeg(index=idx, target=p.request.target, view=p.view, planner=PLANNER_OF_VIEW[p.view],
                               goal_world=(float(p.goal[0]), float(p.goal[1]), float(alt)),
                               target_world=tuple(float(v) for v in p.target), goal_px=c.goal_px,
                               tracked_object_id=c.tracked_object_id, standoff_applied=p.standoff,
                               grounding_id=c.grounding_id, action="land" if p.land else "none"))
        here = p.goal
    return legs
