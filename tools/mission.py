"""plan_mission: ordered, validated navigation legs.

Each leg: target, view, planner, goal world point, tracked object. The target's world point is the tracked
object's pose when the grounding was associated with one (the paper: "once associated, the VICON-tracked target
is used for mission-state monitoring and target-completion verification"), else the projected point.

Order: explicit order words in the instruction ("first", "then", "next", "after that", "finally", ...) keep the
order the targets were named in (a target whose own clause says "first" moves to the front); otherwise FPV legs
go first — their groundings come from the FPV image at the drone's current pose, which stops being current once
the drone flies elsewhere — nearest first, then the remaining legs in the order that minimises the total flight
length (A* lengths on the obstacle map; exhaustive up to 7 legs, nearest-neighbour beyond).

Validation (a refused plan gets no plan_id and says why): every goal inside the geofence (the arena shrunk by
``geofence_margin_m``); a goal inside an inflated obstacle at flight altitude is moved to the nearest free
standoff point; every leg reachable from the previous goal (A* on the occupancy grid at flight altitude).
"""

from __future__ import annotations

import itertools
import math
import re

import numpy as np

from tools.context import ProgressFn, ToolContext
from tools.errors import ToolError
from tools.grounding import ground_view, not_found_error
from tools.schemas import (
    PLANNER_OF_VIEW,
    GroundedCandidate,
    LegRequest,
    MissionLeg,
    PlanMissionInput,
    PlanMissionOutput,
)
from tools.trajectory import top_view_gap_m

ORDER_WORDS = re.compile(r"\b(first|firstly|then|next|after that|afterwards|followed by|finally|lastly|before|"
                         r"second|third|and then)\b", re.I)
MAX_EXHAUSTIVE = 7
CHECKED_RETRY_THRESHOLD = 0.2  # a rejected grounding is replaced by a tracked-object match down to this score
NMPC_GOAL_MARGIN_M = 0.05      # a goal keeps this much beyond the NMPC's safe radius of a neighbouring obstacle
STANDOFF_SLACK_M = 0.05        # a standoff must be this much nearer its target than any other obstacle
# a standoff outside the top camera's view costs this much extra distance: the top-view planner cannot plan to
# it, and the FPV one only if its floor point is in view (targets at the arena's edge) ...
OFF_TOP_VIEW_PENALTY_M = 0.3
# ... plus this much per metre outside: the top-view planner needs a straight relay link that long (none beyond
# ``RELAY_MAX_M``), and the farther out, the likelier the target itself blocks it
OFF_TOP_VIEW_PER_M = 1.0
LANDING_CHECK_Z_M = 0.05  # height at which a landing point must be free of obstacles [m]


class Refusal(Exception):
    pass


def has_order_words(instruction: str | None) -> bool:
    return bool(instruction and ORDER_WORDS.search(instruction))


def explicit_order(targets: list[str], instruction: str) -> list[int]:
    """Indices of ``targets`` in the order the instruction asks for: as named, except that a target whose clause
    contains 'first' goes to the front."""
    text = instruction.lower()
    clauses = re.split(r"[,;.]|\bthen\b|\band\b|\bafter that\b|\bnext\b", text)
    first = []
    for i, t in enumerate(targets):
        key = t.lower().strip()
        key = re.sub(r"^(the|a|an)\s+", "", key)
        for c in clauses:
            if key and key in c and re.search(r"\bfirst(ly)?\b", c):
                first.append(i)
                break
    return first + [i for i in range(len(targets)) if i not in first]


def _cell(grid, xy) -> tuple[int, int]:
    rc = grid.world_to_cell(np.asarray(xy, float))
    return int(np.clip(rc[0], 0, grid.shape[0] - 1)), int(np.clip(rc[1], 0, grid.shape[1] - 1))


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


def standoff_point(ctx: ToolContext, grid, target_xy, altitude: float, drone_xy) -> np.ndarray | None:
    """Where to hover beside a target that stands in the flight band: the point nearest the target (a little
    towards the drone) that keeps ``obstacle_inflation_m + standoff_m`` from every obstacle, is free on the
    flight grid and inside the geofence, and stands nearer the target's footprint than any other obstacle's
    (low ones included: a goal over a bin beside the vacuum cleaner is the bin's to anyone watching). The
    arena's edge needs only the grid's margin, not the standoff (it is not an obstacle). Points the top view
    shows are preferred, and of the others those nearer the view (``OFF_TOP_VIEW_PENALTY_M``,
    ``OFF_TOP_VIEW_PER_M``). None if no point qualifies within 1.2 m."""
    cfg, arena = ctx.config, ctx.arena
    wide = ctx.obstacle_map.grid(altitude, cfg.obstacle_inflation_m, cfg.grid_resolution_m, beyond_m=0.5)
    rr, cc = np.nonzero(wide.clearance_m >= cfg.obstacle_inflation_m + cfg.standoff_m)
    pts = wide.cell_to_world(np.stack([rr, cc], 1))
    t = np.asarray(target_xy, float)
    d_t = np.hypot(pts[:, 0] - t[0], pts[:, 1] - t[1])
    keep = (d_t <= 1.2) & arena.contains_xy(pts[:, 0], pts[:, 1], cfg.geofence_margin_m)
    pts, d_t = pts[keep], d_t[keep]
    if len(pts):
        free = grid.is_free_xy(pts)
        pts, d_t = pts[free], d_t[free]
    if not len(pts):
        return None
    foot = ctx.obstacle_map.footprint_distances(pts)
    own = int(np.argmin(ctx.obstacle_map.footprint_distances(t[None])[0]))  # the target's footprint
    others = np.delete(foot, own, axis=1)
    ambiguous = (others.min(axis=1) < foot[:, own] + STANDOFF_SLACK_M) if others.shape[1] else np.zeros(len(pts), bool)
    gap = top_view_gap_m(ctx.observation.top_camera, pts)
    score = d_t + 0.05 * np.hypot(pts[:, 0] - drone_xy[0], pts[:, 1] - drone_xy[1]) + 10.0 * ambiguous \
        + OFF_TOP_VIEW_PENALTY_M * (gap > 0) + OFF_TOP_VIEW_PER_M * np.minimum(gap, 10.0)
    return pts[int(np.argmin(score))]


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


def _nearest_outside(ctx: ToolContext, grid, target_xy, altitude: float, fallback) -> np.ndarray:
    """Nearest free grid point to ``target_xy`` that ``outside_nmpc_cylinders`` leaves in place; ``fallback``
    when none is within 1 m."""
    rr, cc = np.nonzero(grid.free)
    pts = grid.cell_to_world(np.stack([rr, cc], 1))
    d = np.hypot(pts[:, 0] - target_xy[0], pts[:, 1] - target_xy[1])
    for i in np.argsort(d)[:4000]:
        if d[i] > 1.0:
            break
        p = pts[i]
        if np.hypot(*(outside_nmpc_cylinders(ctx, p, altitude, target_xy=target_xy) - p)) < 1e-6:
            return np.asarray(p, float)
    return np.asarray(fallback, float)


def astar_length(grid, a_xy, b_xy) -> float:
    """A* path length [m] between two world points on the grid (inf if unreachable)."""
    from world.astar import astar
    from world.geometry import path_length

    s, g = _cell(grid, a_xy), _cell(grid, b_xy)
    free = grid.free.copy()
    free[s] = True  # the start may sit on an inflated margin (e.g. the drone on its pad)
    cells = astar(free, s, g)
    return path_length(cells, grid.resolution_m)


LAND_WORDS = re.compile(r"\b(land|landing|touch down|set down)\b", re.I)


def _checked(ctx: ToolContext, req: LegRequest, view: str, cand: GroundedCandidate,
             warnings: list[str]) -> tuple[str, GroundedCandidate]:
    """The candidate if it is plausibly the target, else the best one that is (same view, then the other one).

    Implausible (``tools.ranking.plausible_candidates``): the grounded point lies on a tracked object of another
    category (the box is on the wrong object), under the drone itself, or a tracked object of the right category
    exists among the detections and this one is not it. Refuses rather than fly to the wrong object."""
    from tools.ranking import plausible_candidates

    cat = cand.category
    ok, dropped = plausible_candidates(ctx, [cand], cat)
    if ok and not (cat and cand.tracked_category != cat and _other_matches(ctx, req.target, view, cat)):
        return view, cand
    why = dropped[0] if dropped else f"{cand.grounding_id} is not the tracked {cat}"
    for v, thr in ((view, None), ("fpv" if view == "top" else "top", None), (view, CHECKED_RETRY_THRESHOLD),
                   ("fpv" if view == "top" else "top", CHECKED_RETRY_THRESHOLD)):
        g = ground_view(ctx, req.target, v, thr)
        good, _ = plausible_candidates(ctx, g.candidates, g.category)
        good = [c for c in good if not cat or c.tracked_category == cat] or \
            ([] if any(c.tracked_category == cat for c in g.candidates) else good)
        if good:
            warnings.append(f"'{req.target}': the chosen detection was rejected ({why}); using {good[0].grounding_id} "
                            f"in the {v} view" + (f" (score {good[0].score:.2f}, found at threshold {thr})"
                                                  if thr is not None else "") + (f", associated with the tracked {cat} {good[0].tracked_object_id}"
                                                  if good[0].tracked_object_id else ""))
            return v, good[0]
    raise Refusal(f"the detection of '{req.target}' is not a plausible {cat or 'target'} ({why}) and no other "
                  "detection in either view is; try: rephrase it, lower the threshold, or move the drone so the FPV "
                  "camera sees it")


def _other_matches(ctx: ToolContext, phrase: str, view: str, cat: str) -> bool:
    """Some detection of ``phrase`` in ``view`` is associated with a tracked object of ``cat``."""
    return any(c.tracked_category == cat for c in ground_view(ctx, phrase, view).candidates)


def _is_land(req: LegRequest, cand: GroundedCandidate) -> bool:
    return req.action == "land" or (req.action == "auto" and cand.category == "landing_site")


def _resolve(ctx: ToolContext, req: LegRequest, warnings: list[str] | None = None) -> tuple[str, GroundedCandidate]:
    """(view, candidate) for one requested leg, checked to be the target; raises Refusal with a reason."""
    view, cand = _resolve_raw(ctx, req)
    return _checked(ctx, req, view, cand, warnings if warnings is not None else [])


def _resolve_raw(ctx: ToolContext, req: LegRequest) -> tuple[str, GroundedCandidate]:
    if req.grounding_id is not None:
        try:
            rec = ctx.grounding(req.grounding_id)
        except ToolError as e:
            raise Refusal(f"{e.message}; {e.hint}") from e
        if req.view is not None and req.view != rec.view:
            raise Refusal(f"grounding {req.grounding_id} was made in the {rec.view} view, not {req.view}; "
                          "ground the target in that view or drop the view")
        return rec.view, rec.candidate
    view = req.view
    if view is None:
        from tools.views import recommend, view_evidence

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
        err = not_found_error(g, "fpv" if view == "top" else "top")
        raise Refusal(f"{err.message}; try: {err.hint}")
    return view, g.candidates[0]


def _refuse(reason: str, legs=None, order_reason: str = "") -> PlanMissionOutput:
    return PlanMissionOutput(accepted=False, plan_id=None, legs=legs or [], order_reason=order_reason, refusal=reason)


def plan_mission(ctx: ToolContext, inp: PlanMissionInput, progress: ProgressFn | None = None) -> PlanMissionOutput:
    cfg = ctx.config
    alt = inp.altitude_m or cfg.altitude_m
    ctx.observe(refresh=False)
    drone_xy = np.asarray(ctx.drone_state().position[:2], float)
    tracked = {o.id: o for o in ctx.tracked_objects()}
    arena = ctx.arena
    grid = ctx.obstacle_map.grid(alt, cfg.obstacle_inflation_m, cfg.grid_resolution_m)
    warnings: list[str] = []

    # 1. resolve each target to a view and a grounded candidate, and its goal point
    items = []
    for k, req in enumerate(inp.targets):
        try:
            view, cand = _resolve(ctx, req, warnings)
        except Refusal as e:
            return _refuse(f"leg {k} ('{req.target}'): {e}")
        obj = tracked.get(cand.tracked_object_id) if cand.tracked_object_id else None
        target = np.array(obj.position if obj is not None else cand.world, float)
        if obj is None:
            warnings.append(f"'{req.target}' has no motion-capture object within {cfg.association_radius_m} m; "
                            "its projected point is used for monitoring")
        if not arena.contains_xy(float(target[0]), float(target[1]), cfg.geofence_margin_m):
            return _refuse(f"leg {k} ('{req.target}'): its goal ({target[0]:.2f}, {target[1]:.2f}) m is outside the "
                           f"geofence (arena x [{arena.xmin}, {arena.xmax}], y [{arena.ymin}, {arena.ymax}] m less "
                           f"{cfg.geofence_margin_m} m); it cannot be flown to — pick another target or candidate")
        goal_xy, standoff = target[:2].copy(), False
        if not grid.is_free_xy(goal_xy[None])[0]:
            p = standoff_point(ctx, grid, goal_xy, alt, drone_xy)
            if p is None or not arena.contains_xy(float(p[0]), float(p[1]), cfg.geofence_margin_m):
                return _refuse(f"leg {k} ('{req.target}'): the target stands inside an obstacle at {alt:.1f} m and no "
                               "free standoff point exists nearby")
            goal_xy, standoff = np.asarray(p, float), True
        pushed = outside_nmpc_cylinders(ctx, goal_xy, alt, target_xy=target[:2])
        if np.hypot(*(pushed - goal_xy)) > 0.01:
            # of the free points outside the neighbours' cylinders, the one nearest the target (a radial push
            # from a big neighbour can slide the goal along to another object)
            pushed = _nearest_outside(ctx, grid, target[:2], alt, pushed)
            if not grid.is_free_xy(pushed[None])[0] or \
                    not arena.contains_xy(float(pushed[0]), float(pushed[1]), cfg.geofence_margin_m):
                # no free point just outside: keep the goal (the monitor replans if the leg stalls there)
                warnings.append(f"'{req.target}': its goal lies inside the controller's safety radius of an "
                                "obstacle and no free point outside it is near; the leg may stall short of it")
                pushed = goal_xy
        if np.hypot(*(pushed - goal_xy)) > 0.01:
            warnings.append(f"'{req.target}': goal moved {np.hypot(*(pushed - goal_xy)):.2f} m to "
                            f"({pushed[0]:.2f}, {pushed[1]:.2f}), outside the controller's safety radius of an "
                            "obstacle")
            goal_xy, standoff = pushed, True
        items.append(dict(req=req, view=view, cand=cand, obj=obj, target=target, goal=goal_xy, standoff=standoff))
    land = [_is_land(it["req"], it["cand"]) for it in items]
    if not any(land) and inp.instruction and LAND_WORDS.search(inp.instruction) and items \
            and items[-1]["req"].action == "auto":
        land[-1] = True  # "fly to the blue box and land": touch down at the last named target
    ground_grid = None
    for i, it in enumerate(items):
        if not land[i]:
            continue
        # a landing needs free floor, not just free air: anything standing there (of any height) is in the way
        ground_grid = ground_grid or ctx.obstacle_map.grid(LANDING_CHECK_Z_M, cfg.obstacle_inflation_m,
                                                           cfg.grid_resolution_m)
        if not ground_grid.is_free_xy(it["goal"][None])[0]:
            p = nearest_free(ground_grid, it["goal"], cfg.obstacle_inflation_m + cfg.standoff_m, prefer_xy=drone_xy)
            if p is None or not arena.contains_xy(float(p[0]), float(p[1]), cfg.geofence_margin_m) \
                    or not grid.is_free_xy(np.asarray(p, float)[None])[0]:
                return _refuse(f"'{it['req'].target}': there is no free floor to land on at or beside it")
            it["goal"], it["standoff"] = np.asarray(p, float), True
            warnings.append(f"'{it['req'].target}': something stands at the landing point; landing beside it at "
                            f"({p[0]:.2f}, {p[1]:.2f})")

    # 2. order
    n = len(items)
    if inp.order == "as_given" or (inp.order == "auto" and has_order_words(inp.instruction)):
        order = explicit_order([it["req"].target for it in items], inp.instruction or "") if inp.instruction \
            else list(range(n))
        order_reason = ("explicit order words in the instruction: legs keep the requested order"
                        if inp.order == "auto" else "order as given")
    else:
        fpv = [i for i in range(n) if items[i]["view"] == "fpv"]
        rest = [i for i in range(n) if items[i]["view"] != "fpv"]
        order, here = [], drone_xy
        while fpv:  # FPV legs first, nearest first, while the FPV observation is current
            j = min(fpv, key=lambda i: float(np.hypot(*(items[i]["goal"] - here))))
            order.append(j); fpv.remove(j); here = items[j]["goal"]
        if rest:
            pts = [here] + [items[i]["goal"] for i in rest]
            m = len(pts)
            D = np.full((m, m), math.inf)
            for a in range(m):
                for b in range(m):
                    if a != b:
                        D[a, b] = astar_length(grid, pts[a], pts[b]) if b > 0 else 0.0
            if len(rest) <= MAX_EXHAUSTIVE:
                best = min(itertools.permutations(range(1, m)),
                           key=lambda p: D[0, p[0]] + sum(D[p[i], p[i + 1]] for i in range(len(p) - 1)))
            else:
                best, cur, left = [], 0, set(range(1, m))
                while left:
                    cur = min(left, key=lambda b: D[cur, b]); best.append(cur); left.remove(cur)
            order += [rest[b - 1] for b in best]
        order_reason = ("no order words: FPV legs first while the FPV observation is current, then the shortest "
                        "flight order" if any(it["view"] == "fpv" for it in items) else
                        "no order words: shortest flight order")

    # a landing ends the flight: land legs go last (stable), whatever the order above
    order = [i for i in order if not land[i]] + [i for i in order if land[i]]

    # 3. reachability along the order
    legs, here = [], drone_xy
    for idx, i in enumerate(order):
        it = items[i]
        if not math.isfinite(astar_length(grid, here, it["goal"])):
            return _refuse(f"leg {idx} ('{it['req'].target}'): no collision-free route at {alt:.1f} m from "
                           f"({here[0]:.2f}, {here[1]:.2f}) to ({it['goal'][0]:.2f}, {it['goal'][1]:.2f})")
        c = it["cand"]
        legs.append(MissionLeg(index=idx, target=it["req"].target, view=it["view"], planner=PLANNER_OF_VIEW[it["view"]],
                               goal_world=(float(it["goal"][0]), float(it["goal"][1]), float(alt)),
                               target_world=tuple(float(v) for v in it["target"]), goal_px=c.goal_px,
                               tracked_object_id=c.tracked_object_id, standoff_applied=it["standoff"],
                               grounding_id=c.grounding_id, action="land" if land[i] else "none"))
        here = it["goal"]
    out = PlanMissionOutput(accepted=True, plan_id=None, legs=legs, order_reason=order_reason, warnings=warnings)
    plan_id = ctx.missions.add(out)
    return out.model_copy(update={"plan_id": plan_id})
