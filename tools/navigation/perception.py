"""Grounding a phrase in one view, and which detections are plausibly the target.

``ground_view`` is the shared routine of ``ground``, ``select_views``, ``rank_candidates`` and ``plan_mission``:
it runs the detector once per (observation, view, phrase), keeps boxes with score >= threshold, turns each box
centre (the goal pixel) into a world point (top: known camera height; FPV: depth + drone pose) and associates it
with the nearest tracked object within ``association_radius_m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tools.context import GroundingRecord, ToolContext
from tools.detection.base import Detection
from tools.errors import InvalidRequest, TargetNotFound, UnknownTarget
from tools.projection import associate, project_fpv, project_top
from tools.schemas import GroundedCandidate, PixelBox

DUPLICATE_M = 0.25      # detections whose world points are closer than this are one object
LOW_SCORE_PROBE = 0.05  # detections down to this score are looked at only to tell the user what almost matched
UNDER_DRONE_M = 0.35    # a detection this close to the drone is the pad/spot it stands on (or the drone itself)


@dataclass
class ViewGrounding:
    """Everything ``ground_view`` found for one phrase in one view."""

    phrase: str
    view: str
    known: bool                          # the detector can look for this phrase at all
    category: str | None
    note: str                            # how the phrase was understood / why not
    threshold: float
    candidates: list[GroundedCandidate]  # score >= threshold, best first
    best_below: float                    # best score under the threshold (0 if none)
    detections: list[Detection]          # raw detections >= threshold, same order as candidates


def other_view(view: str) -> str:
    return "fpv" if view == "top" else "top"


def phrase_category(ctx: ToolContext, phrase: str) -> tuple[bool, str | None, str]:
    """(the detector can look for it, its catalogue category or None, how it was understood)."""
    info = ctx.detector.understand(phrase)
    cat = info.category
    if cat is None and info.known:  # open-vocabulary detector: a catalogue name only for the height prior
        try:
            from world.catalogue import resolve_name
            cat = resolve_name(phrase)
        except ImportError:  # pragma: no cover
            cat = None
    return info.known, cat, info.note


def _raw_detections(ctx: ToolContext, view: str, phrase: str, floor_threshold: float) -> list[Detection]:
    obs_id, _ = ctx.observe(refresh=False)
    key = (obs_id, view, phrase, round(floor_threshold, 4))
    if key not in ctx.detection_cache:
        depth = ctx.observation.fpv_depth if view == "fpv" else None
        ctx.detection_cache[key] = ctx.detector.detect(ctx.image(view), [phrase], threshold=floor_threshold,
                                                       depth=depth)
    return ctx.detection_cache[key]


def world_of(ctx: ToolContext, view: str, box: tuple[float, float, float, float], category: str | None) -> np.ndarray:
    obs = ctx.observation
    centre = (0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3]))
    if view == "top":
        return project_top(obs.top_camera, centre, category, ctx.config.top_object_height_m)
    return project_fpv(obs.fpv_camera, obs.fpv_depth, box)


def ground_view(ctx: ToolContext, phrase: str, view: str, threshold: float | None = None,
                max_candidates: int = 10) -> ViewGrounding:
    if view not in ("top", "fpv"):
        raise InvalidRequest(f"unknown view {view!r}", "use 'top' or 'fpv'")
    thr = ctx.config.detection_threshold if threshold is None else float(threshold)
    known, category, note = phrase_category(ctx, phrase)
    if not known:
        return ViewGrounding(phrase, view, False, None, note, thr, [], 0.0, [])
    obs_id, obs = ctx.observe(refresh=False)
    raw = _raw_detections(ctx, view, phrase, min(thr, LOW_SCORE_PROBE))
    above = [d for d in raw if d.score >= thr]
    best_below = max((d.score for d in raw if d.score < thr), default=0.0)
    tracked = ctx.tracked_objects(float(getattr(obs, "t", 0.0)))
    drone_pos = tuple(float(v) for v in ctx.drone_state().position)
    cands, dets = [], []
    for d in above:
        if len(cands) >= max_candidates:
            break
        try:
            w = world_of(ctx, view, d.box, category)
        except ValueError:
            continue  # no depth / no plane hit: cannot be navigated to from this view
        if any(math.hypot(w[0] - c.world[0], w[1] - c.world[1]) < DUPLICATE_M for c in cands):
            continue  # a second peak on the same object (big objects): keep the better-scored one
        obj, dist = associate(w, tracked, ctx.config.association_radius_m, category)
        gid = ctx.new_grounding_id()
        cand = GroundedCandidate(
            grounding_id=gid, phrase=phrase, category=d.category or category, score=round(d.score, 4),
            box=PixelBox(row_min=d.box[0], col_min=d.box[1], row_max=d.box[2], col_max=d.box[3]),
            goal_px=d.center, world=tuple(float(v) for v in w),
            tracked_object_id=obj.id if obj is not None else None,
            tracked_category=obj.category if obj is not None else None,
            association_distance_m=None if dist is None else round(dist, 4))
        ctx.groundings[gid] = GroundingRecord(cand, view, obs_id, drone_pos)
        cands.append(cand)
        dets.append(d)
    return ViewGrounding(phrase, view, True, category, note, thr, cands, best_below, dets)


def not_found_error(g: ViewGrounding, other_view: str | None = None) -> TargetNotFound:
    if not g.known:
        return UnknownTarget(f"'{g.phrase}': {g.note}", "rephrase the target with a common object name")
    tips = []
    if other_view:
        tips.append(f"ground it in the '{other_view}' view")
    if g.best_below > 0:
        tips.append(f"lower the threshold (best score below {g.threshold:.2f} was {g.best_below:.2f})")
    else:
        tips.append("lower the threshold")
    tips.append("rephrase the target")
    return TargetNotFound(f"no detection of '{g.phrase}' with score >= {g.threshold:.2f} in the {g.view} view",
                          "; ".join(tips))


def plausible_candidates(ctx: ToolContext, cands, category: str | None):
    """Candidates worth choosing among, and a note per dropped one.

    Dropped: a detection under the drone (the top camera sees the drone's own take-off spot, or the drone, as a
    pad: flying "to" it is no mission), a detection whose associated tracked object is of another category (the
    box is on the wrong object), and — when some detection is associated with a tracked object of the target's
    category (or motion capture tracks objects of that category at all) — the detections that are not (the paper
    associates targets with the tracked objects: a detection of a tracked kind away from all of them is not it)."""
    drone = np.asarray(ctx.drone_state().position[:2], float)
    keep, dropped = [], []
    for c in cands:
        if math.hypot(c.world[0] - drone[0], c.world[1] - drone[1]) <= UNDER_DRONE_M:
            dropped.append(f"{c.grounding_id} at ({c.world[0]:.2f}, {c.world[1]:.2f}) is under the drone")
        elif category and c.tracked_category and c.tracked_category != category:
            dropped.append(f"{c.grounding_id} lies on the tracked {c.tracked_category} {c.tracked_object_id}")
        else:
            keep.append(c)
    tracked_cats = {o.category for o in ctx.tracked_objects()}
    if category and (category in tracked_cats or any(c.tracked_category == category for c in keep)):
        for c in [c for c in keep if c.tracked_category != category]:
            dropped.append(f"{c.grounding_id} at ({c.world[0]:.2f}, {c.world[1]:.2f}) is not within "
                           f"{ctx.config.association_radius_m} m of a tracked {category}")
        keep = [c for c in keep if c.tracked_category == category]
    return keep, dropped
