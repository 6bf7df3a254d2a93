"""Vectorised ray casting against the scene: oriented boxes, vertical cylinders and the floor plane.

Both cameras are pinholes, so one caster serves the top view and the FPV. Rays come from
``PinholeCamera.pixel_rays`` (unit depth along the optical axis), so the ray parameter of a hit *is* the depth
along the optical axis that a depth camera reports.

Pass 1 finds the nearest primitive per ray in float32 over (rays x primitives) arrays; pass 2 recomputes only
the winners in float64 and returns the hit point, normal, face and primitive-local coordinates the shader needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

try:  # numba (a declared dependency) compiles the per-pixel loops; the numpy path below is the fallback
    import numba
except ImportError:  # pragma: no cover
    numba = None

from world.camera import PinholeCamera
from world.scene import Scene, SceneObject, Shape

FLOOR_ID = -1  # public id of a floor pixel (no object)
WALL_ID = -2   # public id of a wall pixel
NONE_ID = -3   # ray hit nothing (open sky / beyond the scene)
_EPS = 1e-6
_CHUNK = 16384  # rays per block: keeps (rays x primitives) arrays small

# face codes
FACE_PX, FACE_NX, FACE_PY, FACE_NY, FACE_TOP, FACE_BOTTOM, FACE_CYL, FACE_FLOOR, FACE_NONE = range(9)


@dataclass(frozen=True)
class Primitives:
    """The scene's solids as flat arrays. Prim index p: walls first, then objects, then extras.

    public_id[p]: index into ``scene.objects`` for objects, WALL_ID for walls, ``len(objects) + k`` for extras;
    an object drawn with several parts (``render_parts``) has several prims with the same public id.
    """

    objects: tuple[SceneObject, ...]
    public_id: np.ndarray      # (P,) int
    is_cyl: np.ndarray         # (P,) bool
    box_idx: np.ndarray        # (Mb,) prim indices of boxes
    cyl_idx: np.ndarray        # (Mc,) prim indices of cylinders
    cx: np.ndarray             # (P,) centre x
    cy: np.ndarray             # (P,) centre y
    cos: np.ndarray            # (P,) cos yaw
    sin: np.ndarray            # (P,) sin yaw
    half: np.ndarray           # (P, 2) half length, half width (cylinders: radius, radius)
    z0: np.ndarray             # (P,)
    z1: np.ndarray             # (P,)

    @property
    def n(self) -> int:
        return len(self.objects)


def render_parts(obj: SceneObject) -> list[SceneObject]:
    """The primitives that draw ``obj``: itself, or for tables, chairs, sofas and beds a few boxes (top + legs,
    seat + back, ...) inside its bounding box. Occupancy and the NMPC keep using the whole bounding box."""
    L, W, H = obj.size
    if obj.shape is not Shape.BOX or obj.category not in ("table", "chair", "sofa", "bed"):
        return [obj]
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)

    def part(lx, ly, size, z0):
        return obj.model_copy(update={"x": obj.x + c * lx - s * ly, "y": obj.y + s * lx + c * ly,
                                      "size": size, "z0": obj.z0 + z0})

    if obj.category in ("table", "chair"):
        top_t, leg = (0.04, 0.05) if obj.category == "table" else (0.05, 0.04)
        seat_h = H - top_t if obj.category == "table" else min(0.46, 0.55 * H)
        legs = [part(sx * (L / 2 - leg), sy * (W / 2 - leg), (leg, leg, seat_h), 0.0)
                for sx in (-1, 1) for sy in (-1, 1)]
        out = legs + [part(0, 0, (L, W, top_t), seat_h)]
        if obj.category == "chair":  # backrest on the -y (back) edge
            out.append(part(0, -W / 2 + 0.025, (L, 0.05, H - seat_h - top_t), seat_h + top_t))
        return out
    if obj.category == "sofa":
        seat = 0.45
        return [part(0, 0.1, (L - 0.3, W - 0.2, seat), 0.0), part(0, -W / 2 + 0.1, (L, 0.2, H), 0.0),
                part(-L / 2 + 0.075, 0.1, (0.15, W - 0.2, 0.62), 0.0), part(L / 2 - 0.075, 0.1, (0.15, W - 0.2, 0.62), 0.0)]
    # bed: mattress + headboard on the -x end; the headboard is the bed's top, so no part leaves the bounding box
    # that occupancy and the NMPC use (a taller headboard would swallow an FPV camera "above" the bed)
    return [part(0.03, 0, (L - 0.06, W, 0.7 * H), 0.0), part(-L / 2 + 0.03, 0, (0.06, W, H), 0.0)]


def primitives(scene: Scene, extra: tuple[SceneObject, ...] | list[SceneObject] = ()) -> Primitives:
    walls = [w.as_box() for w in scene.walls]
    n_o = len(scene.objects)
    objs, ids = list(walls), [WALL_ID] * len(walls)
    for i, o in enumerate(list(scene.objects) + list(extra)):
        parts = render_parts(o)
        objs += parts
        ids += [i] * len(parts)
    pid = np.array(ids, int)
    is_cyl = np.array([o.shape is Shape.CYLINDER for o in objs], bool)
    yaw = np.array([0.0 if c else o.yaw for o, c in zip(objs, is_cyl)])
    half = np.array([[o.size[0] / 2, (o.size[0] if c else o.size[1]) / 2] for o, c in zip(objs, is_cyl)]).reshape(-1, 2)
    return Primitives(
        objects=tuple(objs), public_id=pid, is_cyl=is_cyl,
        box_idx=np.flatnonzero(~is_cyl), cyl_idx=np.flatnonzero(is_cyl),
        cx=np.array([o.x for o in objs], float), cy=np.array([o.y for o in objs], float),
        cos=np.cos(yaw), sin=np.sin(yaw), half=half,
        z0=np.array([o.z0 for o in objs], float), z1=np.array([o.top for o in objs], float),
    )


@dataclass
class Hits:
    """Per-ray results (N rays). t is inf where nothing was hit."""

    t: np.ndarray       # (N,) ray parameter (= depth along the optical axis for camera rays)
    prim: np.ndarray    # (N,) prim index, -1 floor, -2 nothing
    face: np.ndarray    # (N,) FACE_* code
    point: np.ndarray   # (N, 3) world hit point
    normal: np.ndarray  # (N, 3) world unit normal
    local: np.ndarray   # (N, 3) primitive-local point: (along length, along width, height above base);
    #                     floor: world (x, y, 0); cylinders: (x - cx, y - cy, z - z0)


# ---- pass 1: nearest t per primitive family (float32) -------------------------------------------------------
def _box_t(O, D, P: Primitives, idx):
    """(N, M) entry distance into boxes ``idx`` (inf where missed). O: (N, 3) or (1, 3); D: (N, 3)."""
    f = np.float32
    cx, cy, c, s = (a[idx].astype(f) for a in (P.cx, P.cy, P.cos, P.sin))
    hx, hy = P.half[idx, 0].astype(f), P.half[idx, 1].astype(f)
    z0, z1 = P.z0[idx].astype(f), P.z1[idx].astype(f)
    O = O.astype(f)
    D = D.astype(f)
    ox, oy, oz = O[:, 0:1] - cx, O[:, 1:2] - cy, O[:, 2:3]
    lox, loy = c * ox + s * oy, -s * ox + c * oy
    dx, dy, dz = D[:, 0:1], D[:, 1:2], D[:, 2:3]
    ldx, ldy = c * dx + s * dy, -s * dx + c * dy
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ix = f(1) / np.where(np.abs(ldx) < 1e-12, f(1e-12), ldx)
        iy = f(1) / np.where(np.abs(ldy) < 1e-12, f(1e-12), ldy)
        iz = f(1) / np.where(np.abs(dz) < 1e-12, f(1e-12), dz)
        a1, a2 = (-hx - lox) * ix, (hx - lox) * ix
        tn, tf = np.minimum(a1, a2), np.maximum(a1, a2)
        a1, a2 = (-hy - loy) * iy, (hy - loy) * iy
        tn, tf = np.maximum(tn, np.minimum(a1, a2)), np.minimum(tf, np.maximum(a1, a2))
        a1, a2 = (z0 - oz) * iz, (z1 - oz) * iz
        tn, tf = np.maximum(tn, np.minimum(a1, a2)), np.minimum(tf, np.maximum(a1, a2))
    return np.where((tn <= tf) & (tn > _EPS), tn, np.inf)


def _cyl_t(O, D, P: Primitives, idx):
    """(N, M) entry distance into vertical cylinders ``idx`` (side or top cap; inf where missed)."""
    f = np.float32
    cx, cy, r = P.cx[idx].astype(f), P.cy[idx].astype(f), P.half[idx, 0].astype(f)
    z0, z1 = P.z0[idx].astype(f), P.z1[idx].astype(f)
    O = O.astype(f)
    D = D.astype(f)
    ox, oy, oz = O[:, 0:1] - cx, O[:, 1:2] - cy, O[:, 2:3]
    dx, dy, dz = D[:, 0:1], D[:, 1:2], D[:, 2:3]
    a = np.maximum(dx * dx + dy * dy, f(1e-12))
    b = dx * ox + dy * oy  # half of the usual b
    cc = ox * ox + oy * oy - r * r
    disc = b * b - a * cc
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        ts = (-b - np.sqrt(np.maximum(disc, 0))) / a
        zs = oz + ts * dz
        side = (disc >= 0) & (ts > _EPS) & (zs >= z0) & (zs <= z1)
        t = np.where(side, ts, np.inf)
        izd = f(1) / np.where(np.abs(dz) < 1e-12, f(1e-12), dz)
        for zc in (z1, z0):
            tc = (zc - oz) * izd
            px, py = ox + tc * dx, oy + tc * dy
            cap = (tc > _EPS) & (px * px + py * py <= r * r)
            t = np.minimum(t, np.where(cap, tc, np.inf))
    return t


def _nearest(O, D, P: Primitives, t_floor):
    """Nearest hit per ray: (t, prim) with prim -1 = floor, -2 = nothing."""
    N = len(D)
    best_t = t_floor.astype(np.float64).copy()
    best_p = np.where(np.isfinite(best_t), -1, -2)
    for idx, fn in ((P.box_idx, _box_t), (P.cyl_idx, _cyl_t)):
        if len(idx) == 0:
            continue
        tt = fn(O, D, P, idx)
        k = np.argmin(tt, axis=1)
        tk = tt[np.arange(N), k].astype(np.float64)
        better = tk < best_t
        best_t = np.where(better, tk, best_t)
        best_p = np.where(better, idx[k], best_p)
    return best_t, best_p


def occluded(O: np.ndarray, D: np.ndarray, P: Primitives, t_max: float = np.inf) -> np.ndarray:
    """(N,) whether rays O + t D (t in (0, t_max)) hit any primitive (used for shadows).

    D: (N, 3) directions, or one (3,) direction shared by all rays (a directional light); then each primitive
    is only tested against the origins inside the xy box it can shadow (much faster).
    """
    O = np.asarray(O, float)
    D = np.asarray(D, float)
    hit = np.zeros(len(O), bool)
    if D.ndim == 2:
        for idx, fn in ((P.box_idx, _box_t), (P.cyl_idx, _cyl_t)):
            if len(idx):
                hit |= (fn(O, D, P, idx) < t_max).any(axis=1)
        return hit
    if D[2] <= 1e-6:  # light at or below the horizon: test everything
        return occluded(O, np.broadcast_to(D, O.shape), P, t_max)
    corners = _corners(P)
    casters = np.concatenate([P.box_idx, P.cyl_idx]).astype(np.int64)
    c = corners[casters]
    sweep = c[..., :2] - (c[..., 2:3] / D[2]) * D[None, None, :2]  # where the corners' shadows reach z = 0
    xy = np.concatenate([c[..., :2], sweep], 1)
    los, his = xy.min(1) - 1e-3, xy.max(1) + 1e-3
    if _shadow_kernel is not None and len(casters):
        _shadow_kernel(np.ascontiguousarray(O), D, casters, P.is_cyl, P.cx, P.cy, P.cos, P.sin,
                       P.half[:, 0].copy(), P.half[:, 1].copy(), P.z0, P.z1, los, his, t_max, hit)
        return hit
    Dm = D[None]
    for k, p in enumerate(casters):
        lo, hi = los[k], his[k]
        m = (O[:, 0] >= lo[0]) & (O[:, 0] <= hi[0]) & (O[:, 1] >= lo[1]) & (O[:, 1] <= hi[1]) & \
            (O[:, 2] <= P.z1[p] + 1e-3) & ~hit
        if not m.any():
            continue
        fn = _cyl_t if P.is_cyl[p] else _box_t
        idx = np.flatnonzero(m)
        hit[idx] = fn(O[idx], np.broadcast_to(Dm, (len(idx), 3)), P, np.array([p]))[:, 0] < t_max
    return hit


def _corners(P: Primitives) -> np.ndarray:
    """(P, 8, 3) corners of every primitive's bounding box (cylinders: the square around the circle)."""
    sx = np.array([-1, 1, 1, -1, -1, 1, 1, -1], float)
    sy = np.array([-1, -1, 1, 1, -1, -1, 1, 1], float)
    top = np.array([0, 0, 0, 0, 1, 1, 1, 1], bool)
    lx, ly = P.half[:, :1] * sx, P.half[:, 1:] * sy
    x = P.cx[:, None] + P.cos[:, None] * lx - P.sin[:, None] * ly
    y = P.cy[:, None] + P.sin[:, None] * lx + P.cos[:, None] * ly
    z = np.where(top[None], P.z1[:, None], P.z0[:, None])
    return np.stack([x, y, z], -1)


def cast_camera(camera: PinholeCamera, P: Primitives, *, floor: bool = True) -> Hits:
    """``cast`` for every pixel centre of a camera, testing each primitive only against the pixels inside its
    projected bounding box (a primitive partly behind the camera is tested everywhere). Row-major results."""
    D = camera_rays(camera)
    O = np.asarray(camera.t_wc, float)
    N, H, W = len(D), camera.height, camera.width
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(D[:, 2] < -1e-12, -O[2] / D[:, 2], np.inf) if floor else np.full(N, np.inf)
    t = np.where(t > _EPS, t, np.inf)
    prim = np.where(np.isfinite(t), -1, -2)
    if P.n:
        corners = _corners(P)
        px, depth = camera.project(corners.reshape(-1, 3))
        px, depth = px.reshape(P.n, 8, 2), depth.reshape(P.n, 8)
        behind = (depth <= 1e-6).any(1)
        r0 = np.where(behind, 0, np.clip(np.floor(px[..., 0].min(1)) - 1, 0, H)).astype(np.int64)
        r1 = np.where(behind, H, np.clip(np.ceil(px[..., 0].max(1)) + 2, 0, H)).astype(np.int64)
        c0 = np.where(behind, 0, np.clip(np.floor(px[..., 1].min(1)) - 1, 0, W)).astype(np.int64)
        c1 = np.where(behind, W, np.clip(np.ceil(px[..., 1].max(1)) + 2, 0, W)).astype(np.int64)
        if _primary_kernel is not None:
            _primary_kernel(O, D, W, P.is_cyl, P.cx, P.cy, P.cos, P.sin, P.half[:, 0].copy(), P.half[:, 1].copy(),
                            P.z0, P.z1, r0, r1, c0, c1, t, prim)
        else:
            flat = np.arange(N).reshape(H, W)
            for p in range(P.n):
                if r1[p] <= r0[p] or c1[p] <= c0[p]:
                    continue
                idx = flat[r0[p]:r1[p], c0[p]:c1[p]].ravel()
                fn = _cyl_t if P.is_cyl[p] else _box_t
                tt = fn(O[None], D[idx], P, np.array([p]))[:, 0].astype(np.float64)
                better = tt < t[idx]
                t[idx[better]] = tt[better]
                prim[idx[better]] = p
    out = Hits(t=np.full(N, np.inf), prim=np.full(N, -2), face=np.full(N, FACE_NONE, np.int8),
               point=np.zeros((N, 3)), normal=np.zeros((N, 3)), local=np.zeros((N, 3)))
    _details(O[None], D, P, t, prim, out, slice(0, N))
    return out


# ---- pass 2: details for the winners (float64) ---------------------------------------------------------------
def cast(O: np.ndarray, D: np.ndarray, P: Primitives, *, floor: bool = True) -> Hits:
    """Cast rays ``O + t D`` (O: (3,) or (N, 3); D: (N, 3)) against primitives and the floor z = 0."""
    D = np.asarray(D, float)
    N = len(D)
    O = np.asarray(O, float)
    shared = O.ndim == 1
    if not shared and O.shape != D.shape:
        raise ValueError(f"origins {O.shape} must be (3,) or match directions {D.shape}")
    out = Hits(t=np.full(N, np.inf), prim=np.full(N, -2), face=np.full(N, FACE_NONE, np.int8),
               point=np.zeros((N, 3)), normal=np.zeros((N, 3)), local=np.zeros((N, 3)))
    for i in range(0, N, _CHUNK):
        sl = slice(i, i + _CHUNK)
        _cast_block(O.reshape(1, 3) if shared else O[sl], D[sl], P, floor, out, sl)
    return out


def _cast_block(O, D, P, floor, out: Hits, sl):
    n = len(D)
    Ofull = np.broadcast_to(O, (n, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(D[:, 2] < -1e-12, -Ofull[:, 2] / D[:, 2], np.inf) if floor else np.full(n, np.inf)
    t_floor = np.where(t_floor > _EPS, t_floor, np.inf)
    t, prim = _nearest(O, D, P, t_floor)
    _details(O, D, P, t, prim, out, sl)


def _details(O, D, P, t, prim, out: Hits, sl):
    """Pass 2: hit point, face, normal and local coordinates of the winning primitive of each ray."""
    n = len(D)
    Ofull = np.broadcast_to(O, (n, 3))
    t = t.copy()
    face = np.full(n, FACE_NONE, np.int8)
    normal = np.zeros((n, 3))
    local = np.zeros((n, 3))
    point = Ofull + D * np.where(np.isfinite(t), t, 0)[:, None]

    fl = prim == -1
    face[fl] = FACE_FLOOR
    normal[fl] = (0, 0, 1)
    local[fl] = point[fl] * (1, 1, 0)

    is_cyl = P.is_cyl[np.maximum(prim, 0)] if P.n else np.zeros(n, bool)
    for m, surface_hit in (((prim >= 0) & ~is_cyl, _box_hit), ((prim >= 0) & is_cyl, _cylinder_hit)):
        if m.any():
            t[m], face[m], normal[m], local[m], point[m] = surface_hit(Ofull[m], D[m], P, prim[m], t[m])

    out.t[sl], out.prim[sl], out.face[sl] = t, prim, face
    out.point[sl], out.normal[sl], out.local[sl] = point, normal, local


def _box_hit(o, d, P, p, _t_pass1):
    """(t, face, world normal, local coords, point) of rays o + t d entering boxes p: the slab entry
    recomputed in float64 (pass 1 ran in float32)."""
    c, s = P.cos[p], P.sin[p]
    ox, oy = o[:, 0] - P.cx[p], o[:, 1] - P.cy[p]
    lo = np.stack([c * ox + s * oy, -s * ox + c * oy, o[:, 2]], 1)
    ld = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], 1)
    lo_b = np.stack([-P.half[p, 0], -P.half[p, 1], P.z0[p]], 1)
    hi_b = np.stack([P.half[p, 0], P.half[p, 1], P.z1[p]], 1)
    ldx = np.where(np.abs(ld) < 1e-12, 1e-12, ld)
    a1, a2 = (lo_b - lo) / ldx, (hi_b - lo) / ldx
    tn_axis = np.minimum(a1, a2)
    ax = np.argmax(tn_axis, axis=1)
    tb = tn_axis[np.arange(len(p)), ax]
    lp = lo + ld * tb[:, None]
    sign = -np.sign(ld[np.arange(len(p)), ax])  # the entered face's outward normal
    f = np.where(ax == 0, np.where(sign > 0, FACE_PX, FACE_NX),
                 np.where(ax == 1, np.where(sign > 0, FACE_PY, FACE_NY),
                          np.where(sign > 0, FACE_TOP, FACE_BOTTOM)))
    ln = np.zeros((len(p), 3))
    ln[np.arange(len(p)), ax] = sign
    wn = np.stack([c * ln[:, 0] - s * ln[:, 1], s * ln[:, 0] + c * ln[:, 1], ln[:, 2]], 1)
    local = np.stack([lp[:, 0], lp[:, 1], lp[:, 2] - P.z0[p]], 1)
    return tb, f, wn, local, o + d * tb[:, None]


def _cylinder_hit(o, d, P, p, t_pass1):
    """(t, face, world normal, local coords, point) of rays o + t d hitting cylinders p (side, top or bottom
    disc, whichever comes first), in float64; ``t_pass1`` is pass 1's float32 distance."""
    ox, oy = o[:, 0] - P.cx[p], o[:, 1] - P.cy[p]
    r, z0, z1 = P.half[p, 0], P.z0[p], P.z1[p]
    a = np.maximum(d[:, 0] ** 2 + d[:, 1] ** 2, 1e-24)
    b = d[:, 0] * ox + d[:, 1] * oy
    disc = b * b - a * (ox * ox + oy * oy - r * r)
    ts = (-b - np.sqrt(np.maximum(disc, 0))) / a
    zs = o[:, 2] + ts * d[:, 2]
    side_ok = (disc >= 0) & (ts > _EPS) & (zs >= z0 - 1e-9) & (zs <= z1 + 1e-9)
    dz = np.where(np.abs(d[:, 2]) < 1e-12, 1e-12, d[:, 2])
    tt = (z1 - o[:, 2]) / dz
    tbt = (z0 - o[:, 2]) / dz
    top_ok = (tt > _EPS) & ((ox + tt * d[:, 0]) ** 2 + (oy + tt * d[:, 1]) ** 2 <= r * r * (1 + 1e-9))
    bot_ok = (tbt > _EPS) & ((ox + tbt * d[:, 0]) ** 2 + (oy + tbt * d[:, 1]) ** 2 <= r * r * (1 + 1e-9))
    cand = np.stack([np.where(side_ok, ts, np.inf), np.where(top_ok, tt, np.inf), np.where(bot_ok, tbt, np.inf)], 1)
    which = np.argmin(cand, axis=1)
    tc = cand[np.arange(len(p)), which]
    # float32 pass-1 said "hit"; if float64 disagrees at a grazing edge, fall back to pass-1's t
    tc = np.where(np.isfinite(tc), tc, t_pass1)
    hp = o + d * tc[:, None]
    lx, ly = hp[:, 0] - P.cx[p], hp[:, 1] - P.cy[p]
    nn = np.stack([lx / r, ly / r, np.zeros_like(lx)], 1)
    nn[which == 1] = (0, 0, 1)
    nn[which == 2] = (0, 0, -1)
    face = np.where(which == 0, FACE_CYL, np.where(which == 1, FACE_TOP, FACE_BOTTOM))
    return tc, face, nn, np.stack([lx, ly, hp[:, 2] - z0], 1), hp


def camera_rays(camera: PinholeCamera) -> np.ndarray:
    """(H*W, 3) world ray directions (unit optical-axis depth) through every pixel centre, row-major."""
    return _camera_rays_cached(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy,
                               camera.R_wc.tobytes())


_RAY_CACHE: dict = {}


def _camera_rays_cached(w, h, fx, fy, cx, cy, R_bytes):
    key = (w, h, fx, fy, cx, cy, R_bytes)
    hit = _RAY_CACHE.get(key)
    if hit is None:
        R = np.frombuffer(R_bytes, float).reshape(3, 3)
        cc, rr = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        rc = np.stack([(cc.ravel() - cx) / fx, (rr.ravel() - cy) / fy, np.ones(w * h)], 1)
        hit = rc @ R.T
        if len(_RAY_CACHE) > 64:
            _RAY_CACHE.clear()
        _RAY_CACHE[key] = hit
    return hit


def scaled_camera(camera: PinholeCamera, k: int) -> PinholeCamera:
    """The same camera with k x k pixels per original pixel (for supersampling)."""
    if k == 1:
        return camera
    return PinholeCamera(camera.width * k, camera.height * k, camera.fx * k, camera.fy * k,
                         (camera.cx + 0.5) * k - 0.5, (camera.cy + 0.5) * k - 0.5, camera.R_wc, camera.t_wc)


# ---- compiled kernels (numba) ----------------------------------------------------------------------------------
def _ray_box(ox, oy, oz, dx, dy, dz, cx, cy, c, s, hx, hy, z0, z1):
    """Entry distance of one ray into one oriented box (inf if missed), float64."""
    px, py = ox - cx, oy - cy
    lo = (c * px + s * py, -s * px + c * py, oz)
    ld = (c * dx + s * dy, -s * dx + c * dy, dz)
    bmin = (-hx, -hy, z0)
    bmax = (hx, hy, z1)
    tn, tf = -np.inf, np.inf
    for k in range(3):
        if abs(ld[k]) < 1e-12:
            if lo[k] < bmin[k] or lo[k] > bmax[k]:
                return np.inf
        else:
            a = (bmin[k] - lo[k]) / ld[k]
            b = (bmax[k] - lo[k]) / ld[k]
            if a > b:
                a, b = b, a
            if a > tn:
                tn = a
            if b < tf:
                tf = b
    if tn <= tf and tn > _EPS:
        return tn
    return np.inf


def _ray_cyl(ox, oy, oz, dx, dy, dz, cx, cy, r, z0, z1):
    """Entry distance of one ray into one vertical cylinder (side or caps; inf if missed), float64."""
    px, py = ox - cx, oy - cy
    best = np.inf
    a = dx * dx + dy * dy
    if a > 1e-18:
        b = dx * px + dy * py
        disc = b * b - a * (px * px + py * py - r * r)
        if disc >= 0:
            t = (-b - math.sqrt(disc)) / a
            if t > _EPS:
                z = oz + t * dz
                if z0 <= z <= z1:
                    best = t
    if abs(dz) > 1e-12:
        for zc in (z1, z0):
            t = (zc - oz) / dz
            if _EPS < t < best:
                x, y = px + t * dx, py + t * dy
                if x * x + y * y <= r * r:
                    best = t
    return best


def _primary(O, D, W, is_cyl, cx, cy, cs, sn, hx, hy, z0, z1, r0, r1, c0, c1, t, prim):
    for p in range(len(cx)):
        for r in range(r0[p], r1[p]):
            for col in range(c0[p], c1[p]):
                i = r * W + col
                if is_cyl[p]:
                    tt = _ray_cyl_nb(O[0], O[1], O[2], D[i, 0], D[i, 1], D[i, 2], cx[p], cy[p], hx[p], z0[p], z1[p])
                else:
                    tt = _ray_box_nb(O[0], O[1], O[2], D[i, 0], D[i, 1], D[i, 2], cx[p], cy[p], cs[p], sn[p],
                                     hx[p], hy[p], z0[p], z1[p])
                if tt < t[i]:
                    t[i] = tt
                    prim[i] = p


def _shadow(O, L, casters, is_cyl, cx, cy, cs, sn, hx, hy, z0, z1, los, his, t_max, hit):
    for k in range(len(casters)):
        p = casters[k]
        for i in range(O.shape[0]):
            if hit[i]:
                continue
            if O[i, 0] < los[k, 0] or O[i, 0] > his[k, 0] or O[i, 1] < los[k, 1] or O[i, 1] > his[k, 1]:
                continue
            if O[i, 2] > z1[p] + 1e-3:
                continue
            if is_cyl[p]:
                tt = _ray_cyl_nb(O[i, 0], O[i, 1], O[i, 2], L[0], L[1], L[2], cx[p], cy[p], hx[p], z0[p], z1[p])
            else:
                tt = _ray_box_nb(O[i, 0], O[i, 1], O[i, 2], L[0], L[1], L[2], cx[p], cy[p], cs[p], sn[p],
                                 hx[p], hy[p], z0[p], z1[p])
            if tt < t_max:
                hit[i] = True


if numba is not None:
    _ray_box_nb = numba.njit(cache=True, inline="always")(_ray_box)
    _ray_cyl_nb = numba.njit(cache=True, inline="always")(_ray_cyl)
    _primary_kernel = numba.njit(cache=True, nogil=True)(_primary)
    _shadow_kernel = numba.njit(cache=True, nogil=True)(_shadow)
else:  # pragma: no cover
    _primary_kernel = _shadow_kernel = None
