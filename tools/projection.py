"""Pixel -> world for grounded targets, and association with motion-capture objects.

Top view (the paper's "known camera height"): the goal pixel's ray from the fixed, calibrated camera is cut
with a horizontal plane. A box's image centre lies roughly between the projections of its footprint and its
top face, so the plane is set at half the category's typical height when the category is known (a prior
about object kinds, from the catalogue, not about this scene); at the floor otherwise.

FPV (the paper's depth-assisted projection): pixels inside the box that are not floor (their back-projected
height is above ``floor_z``) and lie on the box's dominant depth layer are back-projected to world points with the
RGB-D depth and the camera pose (from the drone pose). Their horizontal extent across the line of sight is
fully visible; along it only the near surface is, so the centre along the line of sight is the near surface
plus half the visible width (exact for cylinders and square boxes), or the middle of the visible extent when
the top face shows more. A flat target (landing pad) is the middle of its floor points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tools.schemas import TrackedObjectInfo


def category_height(category: str | None) -> float | None:
    """Typical height [m] of a catalogue category (mean of its size range), None if unknown."""
    if not category:
        return None
    try:
        from world.catalogue import CATALOGUE
    except ImportError:  # pragma: no cover
        return None
    k = CATALOGUE.get(category)
    return None if k is None else 0.5 * (k.size_min[2] + k.size_max[2]) + k.z0


def project_top(camera, pixel: tuple[float, float], category: str | None = None,
                default_plane_z: float = 0.0) -> np.ndarray:
    """World point (3,) of a top-view goal pixel: ray cut at half the category height (z of result = floor 0)."""
    h = category_height(category)
    z = 0.5 * h if h is not None else default_plane_z
    p = camera.pixel_to_plane(np.asarray([pixel], float), z)[0]
    if not np.all(np.isfinite(p)):
        raise ValueError(f"top-view pixel {pixel} does not see the plane z={z:.2f} m")
    return np.array([p[0], p[1], 0.0])


@dataclass(frozen=True)
class FpvPoints:
    """Back-projected target points of an FPV box."""

    points: np.ndarray        # (N, 3) world points on the target's visible surface
    depth_m: float            # median depth of the target layer [m]
    valid: bool
    flat: bool = False        # no part of the target stands above the floor (e.g. a landing pad)


def target_points_fpv(camera, depth: np.ndarray, box, *, floor_z: float = 0.04, gap_m: float = 0.2,
                      min_points: int = 4) -> FpvPoints:
    """Points of the target inside ``box`` (row_min, col_min, row_max, col_max) from the depth image (H, W) [m].

    Non-floor pixels are split into depth layers (gaps > ``gap_m``); the layer with the most pixels is the
    target (the box is the target's visible extent, so an occluder in front covers only part of it, and the
    background behind shows only around its edges). A flat target (a landing pad) has no non-floor pixels:
    then all its box's floor points are used (``flat``)."""
    H, W = depth.shape
    r0, c0 = max(0, int(math.floor(box[0]))), max(0, int(math.floor(box[1])))
    r1, c1 = min(H, int(math.ceil(box[2]))), min(W, int(math.ceil(box[3])))
    if r1 <= r0 or c1 <= c0:
        return FpvPoints(np.zeros((0, 3)), float("nan"), False)
    rr, cc = np.mgrid[r0:r1, c0:c1]
    d = depth[r0:r1, c0:c1].ravel().astype(float)
    px = np.stack([rr.ravel(), cc.ravel()], 1).astype(float)
    ok = np.isfinite(d) & (d > 0.05)
    if ok.sum() < min_points:
        return FpvPoints(np.zeros((0, 3)), float("nan"), False)
    pts, d = camera.backproject(px[ok], d[ok]), d[ok]
    above = pts[:, 2] > floor_z
    if above.sum() < max(min_points, 0.1 * len(pts)):  # a flat thing: its points are the floor points in the box
        return FpvPoints(pts, float(np.median(d)), True, flat=True)
    pts, d = pts[above], d[above]
    order = np.argsort(d)
    splits = np.flatnonzero(np.diff(d[order]) > gap_m) + 1
    layers = np.split(order, splits)
    best = max(layers, key=len)
    return FpvPoints(pts[best], float(np.median(d[best])), len(best) >= min_points)


def project_fpv(camera, depth: np.ndarray, box, **kw) -> np.ndarray:
    """World point (3,) (z = 0, the footprint centre) of the target in an FPV box, depth-assisted."""
    tp = target_points_fpv(camera, depth, box, **kw)
    if not tp.valid:
        raise ValueError("no valid depth inside the box")
    pts = tp.points
    cam_xy = np.asarray(camera.t_wc[:2], float)
    centroid = pts[:, :2].mean(0)
    u = centroid - cam_xy
    n = np.linalg.norm(u)
    u = u / n if n > 1e-9 else np.array([1.0, 0.0])
    v = np.array([-u[1], u[0]])
    pu, pv = (pts[:, :2] - cam_xy) @ u, (pts[:, :2] - cam_xy) @ v
    lo_u, hi_u = np.quantile(pu, 0.02), np.quantile(pu, 0.98)
    lo_v, hi_v = np.quantile(pv, 0.02), np.quantile(pv, 0.98)
    cv = 0.5 * (lo_v + hi_v)
    cu = 0.5 * (lo_u + hi_u) if tp.flat else max(0.5 * (lo_u + hi_u), lo_u + 0.5 * (hi_v - lo_v))
    xy = cam_xy + cu * u + cv * v
    return np.array([xy[0], xy[1], 0.0])


def associate(point: np.ndarray, tracked: list[TrackedObjectInfo], radius_m: float = 0.5,
              category: str | None = None) -> tuple[TrackedObjectInfo | None, float | None]:
    """Nearest tracked object (horizontal distance) within ``radius_m``; prefers one of ``category`` when several
    are in range. Returns (object, distance) or (None, nearest distance or None)."""
    if not tracked:
        return None, None
    p = np.asarray(point, float)[:2]
    dists = np.array([math.hypot(o.position[0] - p[0], o.position[1] - p[1]) for o in tracked])
    in_range = np.flatnonzero(dists <= radius_m)
    if len(in_range) == 0:
        return None, float(dists.min())
    if category is not None:
        same = [i for i in in_range if tracked[i].category == category]
        if same:
            in_range = np.array(same)
    i = int(in_range[np.argmin(dists[in_range])])
    return tracked[i], float(dists[i])
