"""What each view shows of a target, and which view to navigate with.

Evidence per view: best score and box, truncation (box touching the image border: the object runs out of the
picture; for the FPV the top border does not count — the pitched-down camera cuts tall objects at the top while
their base, where the FPV planner goes, is in view), occlusion (FPV: how much of a ring around the box is a
nearer, non-floor surface in the depth image, i.e. something standing in front of the target), horizontal
distance from the drone, and whether the target is within the FPV planner's range (~3 m).

Rule (the paper: "even when a target appears in both views, select the observation that provides better
spatial and visual context"): the FPV view wins when it sees the target near (within range), whole (not
truncated) and clear (occlusion below 0.2) — its short-horizon egocentric planner has the best local context
for it, or when the top view does not see the target whole. Otherwise the top view wins when it sees the target
whole: the global map context of the long-horizon planner beats an occluded, truncated or far FPV sighting.
Failing both, the view with any sighting, the higher score first. The agent may override.
"""

from __future__ import annotations

import math

import numpy as np

from tools.context import ToolContext
from tools.navigation.perception import ViewGrounding, ground_view
from tools.projection import target_points_fpv
from tools.schemas import ViewEvidence

OCCLUSION_LIMIT = 0.2
BORDER_PX = 1.0


def truncated(box, shape, *, top_counts: bool = True) -> bool:
    """The box touches the image border. ``top_counts=False`` (FPV): the pitched-down camera cuts tall objects
    off at the top while their base — where the FPV planner goes — is in view, so the top edge does not count."""
    h, w = shape[:2]
    return (top_counts and box.row_min <= BORDER_PX) or box.col_min <= BORDER_PX or box.row_max >= h - BORDER_PX \
        or box.col_max >= w - BORDER_PX


def fpv_occlusion(camera, depth: np.ndarray, box, *, ring_frac: float = 0.3, min_ring_px: int = 3,
                  nearer_m: float = 0.15, floor_z: float = 0.05) -> float:
    """Fraction [0, 1] of a ring around ``box`` whose depth is nearer than the target by ``nearer_m`` and whose
    world point is above the floor: an occluder in front of the target."""
    tp = target_points_fpv(camera, depth, (box.row_min, box.col_min, box.row_max, box.col_max))
    if not tp.valid:
        return 0.0
    H, W = depth.shape
    bh, bw = box.row_max - box.row_min, box.col_max - box.col_min
    gr, gc = max(min_ring_px, ring_frac * bh), max(min_ring_px, ring_frac * bw)
    r0, r1 = max(0, int(box.row_min - gr)), min(H, int(math.ceil(box.row_max + gr)))
    c0, c1 = max(0, int(box.col_min - gc)), min(W, int(math.ceil(box.col_max + gc)))
    rr, cc = np.mgrid[r0:r1, c0:c1]
    inside = (rr >= box.row_min) & (rr < box.row_max) & (cc >= box.col_min) & (cc < box.col_max)
    ring = ~inside
    if ring.sum() == 0:
        return 0.0
    d = depth[r0:r1, c0:c1]
    px = np.stack([rr[ring], cc[ring]], 1).astype(float)
    dr = d[ring]
    ok = np.isfinite(dr) & (dr > 0.05)
    world_z = np.full(len(dr), -1.0)
    world_z[ok] = camera.backproject(px[ok], dr[ok])[:, 2]
    occluder = ok & (dr < tp.depth_m - nearer_m) & (world_z > floor_z)
    # occluders also hide part of the box itself: count nearer non-floor pixels inside it
    din = d[inside]
    pxi = np.stack([rr[inside], cc[inside]], 1).astype(float)
    oki = np.isfinite(din) & (din > 0.05)
    zi = np.full(len(din), -1.0)
    zi[oki] = camera.backproject(pxi[oki], din[oki])[:, 2]
    occ_in = oki & (din < tp.depth_m - nearer_m) & (zi > floor_z)
    return float(max(occluder.mean(), occ_in.mean()))


def view_evidence(ctx: ToolContext, phrase: str, view: str, threshold: float | None
                  ) -> tuple[ViewGrounding, ViewEvidence]:
    """The grounding of ``phrase`` in ``view`` and what it shows of the target (its best detection)."""
    g = ground_view(ctx, phrase, view, threshold)
    obs = ctx.observation
    if not g.candidates:
        return g, ViewEvidence(view=view, detected=False, score=round(g.best_below, 4))
    c = g.candidates[0]
    img = ctx.image(view)
    drone = np.asarray(ctx.drone_state().position, float)
    dist = float(math.hypot(c.world[0] - drone[0], c.world[1] - drone[1]))
    occ = fpv_occlusion(obs.fpv_camera, obs.fpv_depth, c.box) if view == "fpv" else 0.0
    ev = ViewEvidence(view=view, detected=True, score=c.score, box=c.box, goal_px=c.goal_px,
                      truncated=truncated(c.box, img.shape, top_counts=view == "top"), occlusion=round(occ, 3),
                      distance_m=round(dist, 3),
                      within_fpv_range=bool(view == "fpv" and dist <= ctx.config.fpv_range_m), world=c.world,
                      tracked_object_id=c.tracked_object_id, tracked_category=c.tracked_category)
    return g, ev


def recommend(top: ViewEvidence, fpv: ViewEvidence, fpv_range_m: float) -> tuple[str | None, str]:
    """The rule in the module docstring: (view or None, one-line reason)."""
    fpv_clear = fpv.detected and not fpv.truncated and fpv.occlusion < OCCLUSION_LIMIT
    top_whole = top.detected and not top.truncated
    if fpv_clear and fpv.within_fpv_range:
        if top_whole:
            return "fpv", (f"both views see it; FPV sees it whole and unoccluded {fpv.distance_m:.1f} m ahead, "
                           f"within the FPV planner's {fpv_range_m:.0f} m range, the best local context")
        why = "cut off at the top image's border" if top.detected else "not seen from the top"
        return "fpv", f"FPV sees it whole and clear {fpv.distance_m:.1f} m ahead; {why}"
    if top_whole:
        if not fpv.detected:
            return "top", "only the top view sees it; the top view gives the global context to reach it"
        problems = []
        if fpv.occlusion >= OCCLUSION_LIMIT:
            problems.append(f"partly occluded in FPV ({fpv.occlusion:.0%} of its surroundings nearer)")
        if fpv.truncated:
            problems.append("cut off at the FPV image border")
        if not fpv.within_fpv_range:
            problems.append(f"{fpv.distance_m:.1f} m away, beyond the FPV planner's {fpv_range_m:.0f} m range")
        return "top", "top view sees it whole; " + "; ".join(problems or ["better spatial context from above"])
    seen = [e for e in (top, fpv) if e.detected]
    if not seen:
        return None, "not detected in either view: rephrase the target or lower the threshold"
    best = max(seen, key=lambda e: (e.score, e.view == "fpv"))
    return best.view, (f"only a partial sighting ({'truncated' if best.truncated else 'occluded or far'}); "
                       f"{best.view} has the higher score {best.score:.2f}")
