"""The simulator's visibility oracle: which view a careful operator would navigate to a target with.

A benchmark-side judge, never part of the system under test: it reads the simulator's ground truth
(``sim.render.render_ids``, object ids per pixel), which the real system only has as pixels.

Per target and view:

    full_px      pixels of the object's *unoccluded* projection, on a canvas three times the image size (so the
                 part that falls outside the real image is counted too): the object rendered alone
    in_frame_px  the part of ``full_px`` inside the real image
    visible_px   pixels of the real image whose id is the object, in the whole scene (occluders in front)
    in_frame     in_frame_px / full_px      (< 1: cut off at the image border; FPV: at the left, right or bottom
                 border only — the pitched-down camera cuts tall objects off at the top, and the FPV planner
                 navigates to an object's base, so the part above the image is not counted)
    occluded     1 - visible_px / in_frame_px  (how much of what is in frame something nearer hides)
    distance_m   horizontal distance drone -> object centre (FPV: against the planner's range)

A view *sees the target well* when in_frame >= 0.95, occluded <= 0.30 and visible_px >= 12 (enough to detect
at the images' 128 px); the FPV view also needs distance <= fpv_range_m (3 m, the FPV planner's range).

Rule (the paper's "select the observation that provides better spatial and visual context", as a careful
operator applies it): FPV when the FPV sees the target well (near, whole, clear: the best local context); else
top when the top view sees it well (global context); else the view with the most visible pixels when either
shows at least ``MIN_PIXELS``; else none. For a landing-site choice (``selection=True``: the candidates must be
compared with each other) the top view comes first when it sees the target well.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from sim.render import render_ids
from world.camera import PinholeCamera
from world.scene import Scene, SceneObject

WHOLE_IN_FRAME = 0.95
MAX_OCCLUDED = 0.30
MIN_PIXELS = 12


class ViewVisibility(BaseModel):
    """What one camera shows of one object (see the module docstring for the terms)."""

    model_config = ConfigDict(frozen=True)

    view: str
    full_px: int
    in_frame_px: int
    visible_px: int
    in_frame: float = Field(description="fraction of the unoccluded projection inside the image")
    occluded: float = Field(description="fraction of the in-frame projection hidden by something nearer")
    visible: float = Field(description="visible_px / full_px")
    distance_m: float = Field(description="horizontal drone -> object distance [m]")
    good: bool = Field(description="whole, clear, big enough (and, FPV, within range)")


class OracleVerdict(BaseModel):
    model_config = ConfigDict(frozen=True)

    target: str = Field(description="object id")
    view: str | None = Field(description="'top' | 'fpv' | None (neither view shows it)")
    reason: str
    top: ViewVisibility
    fpv: ViewVisibility


def padded_camera(cam: PinholeCamera, pad: int) -> PinholeCamera:
    """The same camera with ``pad`` extra pixels on every side (same pose and focal length)."""
    return PinholeCamera(cam.width + 2 * pad, cam.height + 2 * pad, cam.fx, cam.fy, cam.cx + pad, cam.cy + pad,
                         cam.R_wc, cam.t_wc)


def object_index(scene: Scene, object_id: str) -> int:
    for i, o in enumerate(scene.objects):
        if o.id == object_id:
            return i
    raise KeyError(f"no object {object_id!r} in the scene (objects: {[o.id for o in scene.objects]})")


def view_visibility(scene: Scene, camera: PinholeCamera, index: int, view: str, *, drone_xy, fpv_range_m: float = 3.0,
                    scene_ids: np.ndarray | None = None,
                    extra_objects: tuple[SceneObject, ...] = ()) -> ViewVisibility:
    """Visibility of ``scene.objects[index]`` in ``camera``. ``scene_ids``: a precomputed
    ``render_ids(scene, camera, extra_objects=...)`` (shared by all targets of one view)."""
    obj = scene.objects[index]
    pad = max(camera.width, camera.height)
    alone = scene.model_copy(update={"objects": (obj,), "walls": ()})
    ids_alone = render_ids(alone, padded_camera(camera, pad))
    mask = ids_alone == 0
    if view == "fpv":  # a camera pitched down cuts tall objects off at the top; the planner goes to their base
        mask = mask[pad:]
        full = int(mask.sum())
        mask = np.concatenate([np.zeros((pad, mask.shape[1]), bool), mask])
    else:
        full = int(mask.sum())
    in_frame_px = int(mask[pad:pad + camera.height, pad:pad + camera.width].sum())
    if scene_ids is None:
        scene_ids = render_ids(scene, camera, extra_objects=extra_objects)
    visible_px = int((scene_ids == index).sum())
    in_frame = in_frame_px / full if full else 0.0
    occluded = 1.0 - visible_px / in_frame_px if in_frame_px else 1.0
    dist = float(math.hypot(obj.x - float(drone_xy[0]), obj.y - float(drone_xy[1])))
    good = (in_frame >= WHOLE_IN_FRAME and occluded <= MAX_OCCLUDED and visible_px >= MIN_PIXELS
            and (view != "fpv" or dist <= fpv_range_m))
    return ViewVisibility(view=view, full_px=full, in_frame_px=in_frame_px, visible_px=visible_px,
                          in_frame=round(in_frame, 4), occluded=round(max(0.0, occluded), 4),
                          visible=round(visible_px / full if full else 0.0, 4), distance_m=round(dist, 3), good=good)


def oracle_view(top: ViewVisibility, fpv: ViewVisibility, *, selection: bool = False) -> tuple[str | None, str]:
    """The rule of the module docstring on two visibilities -> (view or None, reason)."""
    if selection and top.good:
        return "top", "a choice between candidates: the top view shows them side by side"
    if fpv.good:
        return "fpv", f"whole and clear in the FPV, {fpv.distance_m:.1f} m away (within range)"
    if top.good:
        why = []
        if fpv.in_frame < WHOLE_IN_FRAME:
            why.append(f"FPV shows {fpv.in_frame:.0%} of it in frame")
        if fpv.occluded > MAX_OCCLUDED:
            why.append(f"FPV: {fpv.occluded:.0%} occluded")
        if fpv.distance_m > 0 and not why:
            why.append("FPV: too small or beyond range")
        return "top", "whole and clear from the top; " + ", ".join(why)
    best = max((top, fpv), key=lambda v: (v.visible_px, v.view == "fpv"))
    if best.visible_px >= MIN_PIXELS:
        return best.view, f"only partly visible anywhere; {best.view} shows the most ({best.visible_px} px)"
    return None, "visible in neither view"


def oracle_for_targets(scene: Scene, top_camera: PinholeCamera, fpv_camera: PinholeCamera, drone_xy,
                       object_ids: list[str], *, fpv_range_m: float = 3.0, selection: bool = False,
                       top_extra: tuple[SceneObject, ...] = ()) -> list[OracleVerdict]:
    """One verdict per object id, for the drone at ``drone_xy`` with ``fpv_camera``. ``top_extra``: objects
    drawn in the top view only (the drone itself)."""
    top_ids = render_ids(scene, top_camera, extra_objects=top_extra)
    fpv_ids = render_ids(scene, fpv_camera)
    out = []
    for oid in object_ids:
        i = object_index(scene, oid)
        t = view_visibility(scene, top_camera, i, "top", drone_xy=drone_xy, fpv_range_m=fpv_range_m,
                            scene_ids=top_ids)
        f = view_visibility(scene, fpv_camera, i, "fpv", drone_xy=drone_xy, fpv_range_m=fpv_range_m,
                            scene_ids=fpv_ids)
        view, reason = oracle_view(t, f, selection=selection)
        out.append(OracleVerdict(target=oid, view=view, reason=reason, top=t, fpv=f))
    return out


def footprint_distance(obj: SceneObject, xy) -> float:
    """Horizontal distance [m] from a point to an object's footprint (0 inside)."""
    p = np.asarray(xy, float)[:2]
    if bool(obj.contains_xy(p[None, :])[0]):
        return 0.0
    poly = obj.footprint_polygon(32)
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(a + t[:, None] * ab - p, axis=1).min())
