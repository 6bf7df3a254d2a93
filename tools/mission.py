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
from tools.schemas import (PLANNER_OF_VIEW, GroundedCandidate, LegRequest, MissionLeg, PlanMissionInput,
                           PlanMissionOutput)

ORDER_WORDS = re.compile(r"\b(first|firstly|then|next|after that|afterwards|followed by|finally|lastly|before|"
                         r"second|third|and then)\b", re.I)
MAX_EXHAUSTIVE = 7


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


def astar_length(grid, a_xy, b_xy) -> float:
    """A* path length [m] between two world points on the grid (inf if unreachable)."""
    from sim.astar import astar, path_length

    s, g = _cell(grid, a_xy), _cell(grid, b_xy)
    free = grid.free.copy()
    free[s] = True  # the start may sit on an inflated margin (e.g. the drone on its pad)
    cells = astar(free, s, g)
    return math.inf if cells is None else path_length(cells, grid.resolution_m)


def _resolve(ctx: ToolContext, req: LegRequest) -> tuple[str, GroundedCandidate]:
    """(view, candidate) for one requested leg; raises Refusal with a reason."""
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
            view, cand = _resolve(ctx, req)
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
            p = nearest_free(grid, goal_xy, cfg.obstacle_inflation_m + cfg.standoff_m, prefer_xy=drone_xy)
            if p is None or not arena.contains_xy(float(p[0]), float(p[1]), cfg.geofence_margin_m):
                return _refuse(f"leg {k} ('{req.target}'): the target stands inside an obstacle at {alt:.1f} m and no "
                               "free standoff point exists nearby")
            goal_xy, standoff = np.asarray(p, float), True
        items.append(dict(req=req, view=view, cand=cand, obj=obj, target=target, goal=goal_xy, standoff=standoff))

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
                               grounding_id=c.grounding_id))
        here = it["goal"]
    out = PlanMissionOutput(accepted=True, plan_id=None, legs=legs, order_reason=order_reason, warnings=warnings)
    plan_id = ctx.missions.add(out)
    return out.model_copy(update={"plan_id": plan_id})
