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
from tools.detection.base import Detection, box_iou
from tools.errors import InvalidRequest, TargetNotFound, UnknownTarget
from tools.projection import associate, project_fpv, project_top
from tools.schemas import GroundedCandidate, PixelBox
from world.catalogue import CATALOGUE

DUPLICATE_M = 0.25      # detections whose world points are closer than this are one object
LOW_SCORE_PROBE = 0.05  # detections down to this score are looked at only to tell the user what almost matched
UNDER_DRONE_M = 0.35    # a detection this close to the drone is the pad/spot it stands on (or the drone itself)
# A target of a kind that carries markers, while motion capture tracks none of that kind, is taken on the
# detector's word only when the detector is sure of it and it looks like nothing else: this score or more, and
# every other category's score on the same box at least ``LOOK_ALIKE_MARGIN`` lower. In generated scenes a
# "water can" asked for where there is none was grounded on a blue bin, and "the chest of drawers" on a shelf,
# each scoring about as high as (or lower than) the detector's own reading of the object; targets that are there
# are tracked, and never meet this rule
UNTRACKED_MIN_SCORE = 0.7
LOOK_ALIKE_MARGIN = 0.2
LOOK_ALIKE_IOU = 0.3    # another category's box overlapping this much is a reading of the same object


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


def mocap_tracks_kind(ctx: ToolContext, category: str | None) -> bool:
    """Whether objects of ``category`` carry motion-capture markers at this site (``ToolConfig.marked_kinds``, by
    default the catalogue's ``tracked`` kinds), so that one present would be among the tracked objects."""
    if not category:
        return False
    if ctx.config.marked_kinds is not None:
        return category in ctx.config.marked_kinds
    kind = CATALOGUE.get(category)
    return bool(kind is not None and kind.tracked)


def look_alike(ctx: ToolContext, cand: GroundedCandidate) -> tuple[str, float] | None:
    """The best-scoring other category the detector reads on ``cand``'s box (overlap >= ``LOOK_ALIKE_IOU``), with
    its score; None when it reads none there. Asks the detector about every catalogue kind it understands, on the
    image the candidate was grounded in (one cached call per image and view); None as well when that image is no
    longer the current one (its box would be read on another picture)."""
    rec = ctx.groundings.get(cand.grounding_id)
    obs_id, _ = ctx.observe(refresh=False)
    if rec is None or rec.observation_id != obs_id:
        return None
    view = rec.view
    names = []
    for k in CATALOGUE.values():
        info = ctx.detector.understand(k.display_name)
        if info.known and (info.category or k.key) != cand.category:
            names.append(k.display_name)
    key = (obs_id, view, "look-alikes", cand.category)
    if key not in ctx.detection_cache:
        depth = ctx.observation.fpv_depth if view == "fpv" else None
        ctx.detection_cache[key] = ctx.detector.detect(ctx.image(view), names, threshold=LOW_SCORE_PROBE,
                                                       depth=depth)
    box = (cand.box.row_min, cand.box.col_min, cand.box.row_max, cand.box.col_max)
    best = None
    for d in ctx.detection_cache[key]:
        cat = d.category or d.phrase
        if cat != cand.category and box_iou(d.box, box) >= LOOK_ALIKE_IOU and (best is None or d.score > best[1]):
            best = (cat, float(d.score))
    return best


def untracked_doubt(ctx: ToolContext, cand: GroundedCandidate, category: str | None,
                    tracked_cats: set[str]) -> str | None:
    """Why a detection of a kind that carries markers (``mocap_tracks_kind``), while motion capture tracks none of
    that kind, is not taken for the target; None when the detector is sure enough (``UNTRACKED_MIN_SCORE``,
    ``LOOK_ALIKE_MARGIN``). A target that is there carries markers; a box without any is most likely a
    look-alike (a bin for a water can, a shelf for a chest of drawers)."""
    if category in tracked_cats or not mocap_tracks_kind(ctx, category):
        return None
    where = f"{cand.grounding_id} at ({cand.world[0]:.2f}, {cand.world[1]:.2f})"
    other = look_alike(ctx, cand)
    if other is not None and other[1] > cand.score - LOOK_ALIKE_MARGIN:
        return (f"{where} looks as much like a {other[0].replace('_', ' ')} ({other[1]:.2f}) as a "
                f"{category.replace('_', ' ')} ({cand.score:.2f}), and motion capture tracks no {category}")
    if cand.score < UNTRACKED_MIN_SCORE:
        return (f"{where} scores only {cand.score:.2f} and motion capture tracks no {category} (a {category} "
                f"there would carry markers)")
    return None


def candidate_doubts(ctx: ToolContext, cands, category: str | None) -> list[str | None]:
    """Per candidate (same order), why it is not plausibly the target, or None when it is.

    Doubted: a detection under the drone (the top camera sees the drone's own take-off spot, or the drone, as a
    pad: flying "to" it is no mission), a detection whose associated tracked object is of another category (the
    box is on the wrong object), when some detection is associated with a tracked object of the target's
    category (or motion capture tracks objects of that category at all) the detections that are not (the paper
    associates targets with the tracked objects: a detection of a tracked kind away from all of them is not it),
    and a detection of a kind that carries markers when motion capture tracks none of it, unless the detector is
    sure and it looks like nothing else (``untracked_doubt``: the target is most likely absent)."""
    drone = np.asarray(ctx.drone_state().position[:2], float)
    tracked_cats = {o.category for o in ctx.tracked_objects()}
    doubts: list[str | None] = []
    for c in cands:
        if math.hypot(c.world[0] - drone[0], c.world[1] - drone[1]) <= UNDER_DRONE_M:
            doubts.append(f"{c.grounding_id} at ({c.world[0]:.2f}, {c.world[1]:.2f}) is under the drone")
        elif category and c.tracked_category and c.tracked_category != category:
            doubts.append(f"{c.grounding_id} lies on the tracked {c.tracked_category} {c.tracked_object_id}")
        else:
            doubts.append(untracked_doubt(ctx, c, category, tracked_cats))
    if category and (category in tracked_cats or any(c.tracked_category == category
                                                     for c, d in zip(cands, doubts) if d is None)):
        for i, c in enumerate(cands):
            if doubts[i] is None and c.tracked_category != category:
                doubts[i] = (f"{c.grounding_id} at ({c.world[0]:.2f}, {c.world[1]:.2f}) is not within "
                             f"{ctx.config.association_radius_m} m of a tracked {category}")
    return doubts


def plausible_candidates(ctx: ToolContext, cands, category: str | None):
    """Candidates worth choosing among (``candidate_doubts`` finds none), and the doubt about each dropped one."""
    doubts = candidate_doubts(ctx, cands, category)
    return [c for c, d in zip(cands, doubts) if d is None], [d for d in doubts if d is not None]
