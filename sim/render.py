"""Renderers for the two cameras: top-view RGB and FPV RGB + metric depth, plus per-pixel object ids.

No OpenGL: ``sim.raycast`` casts one ray per pixel (both cameras are pinholes, so perspective, occlusion and the
top camera's "tall things lean outwards" all come for free), then this module shades each hit:

    colour = albedo(texture, surface coords) * (ambient + diffuse * max(0, n . l) * lit) -> tone -> sensor

``lit`` comes from one shadow ray per pixel towards the light. Textures are procedural (floor planks, tiles,
mats, carpet, drawer fronts, book spines, the landing pad's 'H', ...), computed from primitive-local coordinates
so they stick to objects. ``DomainRandomization`` samples lighting, colour jitter, white balance, exposure/gamma,
blur, vignetting, sensor noise and depth noise/dropout so that images are not flat label maps.

Ids (``render_ids``): index into ``scene.objects`` for objects, ``FLOOR_ID`` (-1), ``WALL_ID`` (-2), ``NONE_ID``
(-3, nothing hit); extra objects (e.g. the drone in the top view) get ``len(scene.objects) + k``. Ground truth
for *labels* (detector training, visibility oracles in tests) only; the system's perception works from pixels.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Union

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy import ndimage

from sim.raycast import (
    FACE_NX,
    FACE_NY,
    FACE_PX,
    FACE_PY,
    FACE_TOP,
    FLOOR_ID,
    NONE_ID,
    WALL_ID,
    Hits,
    cast_camera,
    occluded,
    primitives,
    scaled_camera,
)
from world.camera import PinholeCamera
from world.scene import Scene, SceneObject

FPV_MAX_DEPTH_M = 10.0  # D435i-like usable range; farther hits read 0 (no depth)
__all__ = ["DomainRandomization", "RenderParams", "render_top", "render_fpv", "render_ids", "render_instance_mask",
           "render_fpv_ids", "FLOOR_ID", "WALL_ID", "NONE_ID", "FPV_MAX_DEPTH_M", "colorize_depth"]


# ---- parameters -------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RenderParams:
    """One concrete set of rendering conditions (what ``DomainRandomization.sample`` returns).

    Angles in radians; intensities relative (albedo 1 under ambient 1 stays 1); noise_sigma in [0, 1] units of
    full scale; blur_sigma in pixels; depth_noise: sigma = depth_noise * depth^2 (m, D435i-like); depth_dropout:
    fraction of depth pixels reported as 0; color_jitter: per-object relative brightness/colour sigma.
    """

    light_azimuth: float = math.radians(35.0)
    light_elevation: float = math.radians(65.0)
    light_intensity: float = 0.55
    ambient: float = 0.55
    shadow_strength: float = 0.45
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    exposure: float = 1.0
    gamma: float = 1.0
    color_jitter: float = 0.0
    noise_sigma: float = 0.006
    blur_sigma: float = 0.0
    vignette: float = 0.15
    depth_noise: float = 0.0
    depth_dropout: float = 0.0
    seed: int = 0  # sensor noise, jitter and dropout draws

    @property
    def light_dir(self) -> np.ndarray:
        """Unit vector from a surface towards the light (world)."""
        ce = math.cos(self.light_elevation)
        return np.array([ce * math.cos(self.light_azimuth), ce * math.sin(self.light_azimuth),
                         math.sin(self.light_elevation)])


class DomainRandomization(BaseModel):
    """Ranges for domain randomisation; ``sample(rng)`` draws one ``RenderParams``. ``(lo, hi)`` = uniform."""

    model_config = ConfigDict(frozen=True)

    light_elevation_deg: tuple[float, float] = (40.0, 85.0)
    light_intensity: tuple[float, float] = (0.35, 0.75)
    ambient: tuple[float, float] = (0.40, 0.70)
    shadow_strength: tuple[float, float] = (0.2, 0.6)
    white_balance: float = Field(default=0.07, description="sigma of per-channel gains")
    exposure: tuple[float, float] = (0.8, 1.2)
    gamma: tuple[float, float] = (0.85, 1.15)
    color_jitter: tuple[float, float] = (0.0, 0.12)
    noise_sigma: tuple[float, float] = (0.0, 0.03)
    blur_sigma: tuple[float, float] = (0.0, 0.8)
    vignette: tuple[float, float] = (0.0, 0.35)
    depth_noise: tuple[float, float] = (0.0, 0.004)
    depth_dropout: tuple[float, float] = (0.0, 0.03)

    def sample(self, rng: np.random.Generator) -> RenderParams:
        u = lambda r: float(rng.uniform(*r))  # noqa: E731
        return RenderParams(
            light_azimuth=float(rng.uniform(-math.pi, math.pi)),
            light_elevation=math.radians(u(self.light_elevation_deg)),
            light_intensity=u(self.light_intensity), ambient=u(self.ambient),
            shadow_strength=u(self.shadow_strength),
            white_balance=tuple(float(v) for v in np.clip(1 + self.white_balance * rng.standard_normal(3), 0.7, 1.3)),
            exposure=u(self.exposure), gamma=u(self.gamma), color_jitter=u(self.color_jitter),
            noise_sigma=u(self.noise_sigma), blur_sigma=u(self.blur_sigma), vignette=u(self.vignette),
            depth_noise=u(self.depth_noise), depth_dropout=u(self.depth_dropout),
            seed=int(rng.integers(2**31)),
        )


Randomization = Union[DomainRandomization, RenderParams, None]


def resolve_params(randomization: Randomization, seed: int) -> RenderParams:
    """None -> nominal conditions (sensor noise seeded by ``seed``); DomainRandomization -> a sample drawn with
    ``default_rng(seed)``; RenderParams -> used as given."""
    if randomization is None:
        return RenderParams(seed=seed)
    if isinstance(randomization, RenderParams):
        return randomization
    if isinstance(randomization, DomainRandomization):
        return randomization.sample(np.random.default_rng(seed))
    raise TypeError(f"randomization must be DomainRandomization, RenderParams or None, got {type(randomization)}")


# ---- procedural textures --------------------------------------------------------------------------------------
def _make_noise(n: int = 256, seed: int = 7) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = np.zeros((n, n), np.float32)
    for sigma, w in ((1.0, 0.5), (3.0, 0.3), (8.0, 0.2)):
        layer = ndimage.gaussian_filter(rng.standard_normal((n, n)), sigma, mode="wrap")
        out += w * (layer / (layer.std() + 1e-9)).astype(np.float32)
    return out / out.std()


_NOISE = _make_noise()


def _noise(u: np.ndarray, v: np.ndarray, cell_m: float) -> np.ndarray:
    """Tileable smooth noise, ~N(0, 1), with features ~cell_m .. 8 cell_m."""
    i = np.floor(u / cell_m).astype(np.int64) & 255
    j = np.floor(v / cell_m).astype(np.int64) & 255
    return _NOISE[i, j]


def _hash(a: np.ndarray, b: np.ndarray | float = 0.0) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) per integer lattice point."""
    x = np.sin(np.asarray(a, float) * 12.9898 + np.asarray(b, float) * 78.233) * 43758.5453
    return x - np.floor(x)


def _frac(x):
    return x - np.floor(x)


def _floor_material(name: str, base: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(K, 3) albedo of a floor material at world/local (u, v) metres."""
    g = np.ones_like(u)
    rgb = np.broadcast_to(base, (len(u), 3)).astype(float).copy()
    if name == "wood":
        plank = np.floor(v / 0.16)
        shift = _hash(plank) * 1.7
        joint = _frac((u + shift) / 1.2) < 0.006
        seam = _frac(v / 0.16) < 0.05
        tone = 0.85 + 0.3 * _hash(plank, np.floor((u + shift) / 1.2))
        grain = 1 + 0.06 * np.sin(2 * np.pi * (v * 45 + 2.5 * _noise(u * 0.15, v, 0.01)))
        g = tone * grain * np.where(seam | joint, 0.55, 1.0)
    elif name == "tiles":
        s = 0.4
        grout = (_frac(u / s) < 0.03) | (_frac(v / s) < 0.03)
        g = (0.95 + 0.08 * _hash(np.floor(u / s), np.floor(v / s))) * (1 + 0.03 * _noise(u, v, 0.01))
        rgb[grout] = (120, 118, 112)
    elif name == "carpet":
        g = 1 + 0.10 * _noise(u, v, 0.004) + 0.05 * _noise(u, v, 0.05)
    elif name == "mat":  # interlocking foam mats of a flight arena, two tones
        s = 0.6
        checker = ((np.floor(u / s) + np.floor(v / s)) % 2) == 0
        g = np.where(checker, 1.0, 0.84) * (1 + 0.05 * _noise(u, v, 0.006))
        seam = (_frac(u / s) < 0.012) | (_frac(v / s) < 0.012)
        g = np.where(seam, g * 0.6, g)
    else:  # concrete and anything unknown
        g = 1 + 0.07 * _noise(u, v, 0.01) + 0.06 * _noise(u, v, 0.12)
    return rgb * np.asarray(g, float)[:, None]


@dataclass(frozen=True)
class _Surface:
    """K hits on primitives sharing one texture, with the surface coordinates the procedural patterns use.

    base (K, 3) colour, sz (K, 3) primitive size, is_cyl (K,), key (K,) a per-primitive number that
    decorrelates noise, cxy (K, 2) primitive centre, face (K,) face codes; lx, ly, lz the local coordinates
    (along length, along width, height); u runs along a side face horizontally (around a cylinder); uo, vo
    (sides) and top_u, top_v (tops) are the coordinates offset per object so that noise differs between them.
    """

    base: np.ndarray
    sz: np.ndarray
    is_cyl: np.ndarray
    key: np.ndarray
    cxy: np.ndarray
    face: np.ndarray
    lx: np.ndarray
    ly: np.ndarray
    lz: np.ndarray
    h: np.ndarray
    side: np.ndarray
    u: np.ndarray
    uo: np.ndarray
    vo: np.ndarray
    top_u: np.ndarray
    top_v: np.ndarray

    @classmethod
    def of(cls, base, sz, is_cyl, key, cxy, face, L) -> _Surface:
        lx, ly, lz = L[:, 0], L[:, 1], L[:, 2]
        u = np.where((face == FACE_PX) | (face == FACE_NX), ly, lx)
        u = np.where(is_cyl, np.arctan2(ly, lx) * sz[:, 0] / 2, u)
        return cls(base=base, sz=sz, is_cyl=is_cyl, key=key, cxy=cxy, face=face, lx=lx, ly=ly, lz=lz,
                   h=sz[:, 2], side=face != FACE_TOP, u=u, uo=u + 3.1 * key, vo=lz + 1.7 * key,
                   top_u=lx + 3.1 * key, top_v=ly + 1.7 * key)

    def rgb(self) -> np.ndarray:
        """A fresh (K, 3) float copy of the base colour, for a pattern to paint into."""
        return np.array(self.base, float)

    def face_uv(self) -> tuple[np.ndarray, np.ndarray]:
        """(u, v) of a 2-D pattern laid on every face: the side coordinates on sides, the top's on top."""
        return np.where(self.side, self.uo, self.top_u), np.where(self.side, self.vo, self.top_v)


def _tex_wood(s: _Surface) -> np.ndarray:
    """Furniture wood: grain along the length, no floorboard seams."""
    uo, vo = s.uo, s.vo
    g = 1 + 0.07 * np.sin(2 * np.pi * (np.where(s.side, vo, s.top_v) * 30 + 2.0 * _noise(uo * 0.2, vo, 0.02)))
    return s.rgb() * (g * (1 + 0.03 * _noise(uo, vo, 0.01)))[:, None]


def _tex_wall(s: _Surface) -> np.ndarray:
    g = 1 + 0.025 * _noise(s.uo, s.vo, 0.02)
    g = np.where(s.side & (s.lz < 0.08), 0.62, g)  # skirting board
    g = np.where(s.face == FACE_TOP, 0.9, g)
    return s.rgb() * g[:, None]


def _tex_plain(s: _Surface) -> np.ndarray:
    return s.rgb() * (1 + 0.025 * _noise(*s.face_uv(), 0.01))[:, None]


def _tex_cardboard(s: _Surface) -> np.ndarray:
    """Cardboard with a tape strip over the top."""
    rgb = s.rgb()
    g = 1 + 0.08 * _noise(*s.face_uv(), 0.008)
    face = s.face
    tape = (np.abs(s.ly) < 0.03) & ((face == FACE_TOP) | (face == FACE_PY) | (face == FACE_NY))
    rgb[tape] = (205, 180, 140)
    return rgb * g[:, None]


def _tex_stripes(s: _Surface) -> np.ndarray:
    """Radiator fins on the long faces, grill on top."""
    lx, face = s.lx, s.face
    fins = (_frac(lx / 0.06) < 0.35) & ((face == FACE_PY) | (face == FACE_NY))
    grill = (face == FACE_TOP) & (_frac(lx / 0.03) < 0.4)
    return s.rgb() * np.where(fins | grill, 0.72, 1.0)[:, None]


def _tex_checker(s: _Surface) -> np.ndarray:
    """Rug: border + checker."""
    lx, ly, sz = s.lx, s.ly, s.sz
    hx, hy = sz[:, 0] / 2, sz[:, 1] / 2
    border = (np.abs(lx) > hx - 0.1) | (np.abs(ly) > hy - 0.1)
    chk = ((np.floor(lx / 0.2) + np.floor(ly / 0.2)) % 2) == 0
    g = np.where(border, 0.55, np.where(chk, 1.0, 1.25)) * (1 + 0.06 * _noise(s.top_u, s.top_v, 0.004))
    return np.clip(s.rgb() * g[:, None], 0, 255)


def _tex_label(s: _Surface) -> np.ndarray:
    """Fire extinguisher: white label band, black hose/nozzle cap, darker base ring."""
    lx, ly, lz, h, u, side, sz = s.lx, s.ly, s.lz, s.h, s.u, s.side, s.sz
    rgb = s.rgb()
    band = side & (lz > 0.35 * h) & (lz < 0.6 * h)
    text = band & (_frac(u / 0.02) < 0.5) & (_frac(lz / 0.025) < 0.45) & (lz > 0.42 * h) & (lz < 0.52 * h)
    rgb[band] = (235, 235, 230)
    rgb[text] = (40, 40, 40)
    cap = ((s.face == FACE_TOP) & (np.hypot(lx, ly) < 0.55 * sz[:, 0] / 2)) | (side & (lz > 0.93 * h))
    rgb[cap] = (25, 25, 25)
    hl = side & ~band & ~cap  # a specular-looking highlight stripe gives the cylinder some gloss
    return np.where(hl[:, None], rgb * (1 + 0.12 * np.exp(-((u / (sz[:, 0] / 2) - 0.3) ** 2) * 8))[:, None], rgb)


def _tex_drawers(s: _Surface) -> np.ndarray:
    """Front (local +y) has drawer fronts with handles; elsewhere plain wood."""
    lx, lz, h, sz, face = s.lx, s.lz, s.h, s.sz, s.face
    front = face == FACE_PY
    n_dr = np.maximum(2, np.round(h / 0.26))
    dh = h / n_dr
    seam = front & ((_frac(lz / dh) < 0.05) | (np.abs(lx) > sz[:, 0] / 2 - 0.02))
    k = np.floor(lz / dh)
    handle = front & (np.abs(lx) < 0.08) & (np.abs(lz - (k + 0.55) * dh) < 0.018)
    g = 1 + 0.05 * np.sin(2 * np.pi * (lx * 25 + 1.5 * _noise(s.uo * 0.2, s.vo, 0.02)))
    g = np.where(seam, 0.6, g)
    g = np.where(face == FACE_TOP, 1.08, g)
    rgb = s.rgb() * g[:, None]
    rgb[handle] = (60, 60, 62)
    return rgb


def _tex_books(s: _Surface) -> np.ndarray:
    """Shelf: boards every 0.4 m, coloured book spines on the front."""
    lx, lz = s.lx, s.lz
    rgb = s.rgb()
    front = s.face == FACE_PY
    board = front & (_frac(lz / 0.4) < 0.08)
    slot = np.floor(lx / 0.035)
    shelf_i = np.floor(lz / 0.4)
    hb = _hash(slot + 17 * s.key, shelf_i)
    gap = front & ~board & (_frac(lz / 0.4) > 0.08 + 0.55 + 0.3 * hb)  # books of different heights
    book_rgb = np.stack([60 + 170 * _hash(slot, shelf_i + 1), 50 + 150 * _hash(slot + 3, shelf_i),
                         50 + 150 * _hash(slot + 7, shelf_i + 2)], 1)
    out = np.where((front & ~board)[:, None], book_rgb, rgb)
    out[gap] = rgb[gap] * 0.45
    return out


def _tex_helipad(s: _Surface) -> np.ndarray:
    """Landing pad: dark square, white ring, white 'H'."""
    lx, ly, sz = s.lx, s.ly, s.sz
    r = np.minimum(sz[:, 0], sz[:, 1]) / 2
    rr = np.hypot(lx, ly) / r
    ring = (rr > 0.78) & (rr < 0.9)
    H = ((np.abs(np.abs(lx) - 0.26 * r) < 0.07 * r) & (np.abs(ly) < 0.42 * r)) | \
        ((np.abs(lx) < 0.26 * r) & (np.abs(ly) < 0.065 * r))
    mark = (s.face == FACE_TOP) & (ring | H)
    rgb = s.rgb() * (1 + 0.04 * _noise(s.top_u, s.top_v, 0.005))[:, None]
    rgb[mark] = (240, 240, 235)
    return rgb


def _tex_cross(s: _Surface) -> np.ndarray:
    """Medical bag: white cross on every face."""
    h, face = s.h, s.face
    rgb = s.rgb()
    a, b = (s.u, s.lz - h / 2)
    a = np.where(face == FACE_TOP, s.lx, a)
    b = np.where(face == FACE_TOP, s.ly, b)
    w = 0.25 * np.minimum(s.sz[:, 1], h)
    cross = ((np.abs(a) < w / 3) & (np.abs(b) < w)) | ((np.abs(a) < w) & (np.abs(b) < w / 3))
    rgb[cross] = (245, 245, 245)
    return rgb


def _tex_person(s: _Surface) -> np.ndarray:
    """Legs, shirt (base colour), skin, hair on top."""
    lz, h, side, face = s.lz, s.h, s.side, s.face
    rgb = s.rgb()
    legs = side & (lz < 0.47 * h)
    skin = side & (lz > 0.84 * h)
    hair = (face == FACE_TOP) & (np.hypot(s.lx, s.ly) < 0.5 * s.sz[:, 0] / 2) | (side & (lz > 0.95 * h))
    shoulders = (face == FACE_TOP) & ~hair
    rgb[legs] = (45, 55, 90)
    rgb[skin] = (222, 182, 155)
    rgb[hair] = (55, 38, 28)
    rgb[shoulders] = s.base[shoulders]
    return rgb * (1 + 0.04 * _noise(s.uo, s.vo, 0.01))[:, None]


def _tex_leaves(s: _Surface) -> np.ndarray:
    """Potted plant: terracotta pot, clumpy foliage."""
    uo, vo = s.uo, s.vo
    pot = s.side & (s.lz < 0.3 * s.h)
    g = np.clip(0.8 + 0.45 * _noise(*s.face_uv(), 0.012), 0.3, 1.6)
    out = s.rgb() * g[:, None]
    out[pot] = np.array([165, 85, 55]) * (1 + 0.03 * _noise(uo[pot], vo[pot], 0.01))[:, None]
    return out


def _tex_fabric(s: _Surface) -> np.ndarray:
    g = 1 + 0.08 * _noise(*s.face_uv(), 0.003)
    seam = (s.face == FACE_TOP) & (np.abs(s.ly) > s.sz[:, 1] / 2 - 0.04)
    return s.rgb() * np.where(seam, 0.8 * g, g)[:, None]


def _tex_drone(s: _Surface) -> np.ndarray:
    """Quadrotor seen from above: dark X frame, light propeller discs."""
    lx, ly = s.lx, s.ly
    rgb = s.rgb()
    r = s.sz[:, 0] / 2
    arm = (np.abs(np.abs(lx) - np.abs(ly)) < 0.12 * r)
    prop = np.hypot(np.abs(lx) - 0.62 * r, np.abs(ly) - 0.62 * r) < 0.36 * r
    rgb[:] = (35, 35, 38)
    rgb[prop & ~arm] = (175, 175, 180)
    rgb[~arm & ~prop & (s.face == FACE_TOP)] = (80, 80, 85)
    return rgb


_TEXTURES: dict[str, Callable[[_Surface], np.ndarray]] = {
    "wood": _tex_wood, "wall": _tex_wall, "plain": _tex_plain, "noise": _tex_cardboard, "stripes": _tex_stripes,
    "checker": _tex_checker, "label": _tex_label, "drawers": _tex_drawers, "books": _tex_books,
    "helipad": _tex_helipad, "cross": _tex_cross, "person": _tex_person, "leaves": _tex_leaves,
    "fabric": _tex_fabric, "drone": _tex_drone,
}
_FLOOR_TEXTURES = ("tiles", "carpet", "concrete", "mat")  # floor materials that objects (mats, rugs) reuse


def _albedo(tex: str, base: np.ndarray, sz: np.ndarray, is_cyl: np.ndarray, key: np.ndarray, cxy: np.ndarray,
            face: np.ndarray, L: np.ndarray) -> np.ndarray:
    """(K, 3) albedo in 0..255 for K hits on primitives sharing one texture. Per hit: base colour (K, 3), the
    primitive's size (K, 3), cylinder flag (K,), a per-primitive key (K,) that decorrelates noise, the
    primitive's centre (K, 2); face codes (K,) and local coords L (K, 3): (along length, along width, height).
    Unknown texture names render plain."""
    s = _Surface.of(base, sz, is_cyl, key, cxy, face, L)
    if tex.startswith("floor:"):  # a room's floor patch: the material in world-aligned coordinates
        return _floor_material(tex[6:], base, s.lx + cxy[:, 0], s.ly + cxy[:, 1])
    if tex in _FLOOR_TEXTURES:
        return _floor_material(tex, base, *s.face_uv())
    paint = _TEXTURES.get(tex)
    return s.rgb() if paint is None else paint(s)


# ---- shading --------------------------------------------------------------------------------------------------
_OUTSIDE_RGB = np.array([88, 100, 72], float)  # ground outside a house
_SKY_RGB = np.array([70, 72, 78], float)       # what the FPV sees where no surface is hit (dim ceiling)


def _shadow_casters(prims):
    """Objects that cast shadows: not walls (every room has its own ceiling light) and not flat patches."""
    keep = (prims.public_id != WALL_ID) & (prims.z1 - prims.z0 > 0.02)
    return replace(prims, box_idx=prims.box_idx[keep[prims.box_idx]], cyl_idx=prims.cyl_idx[keep[prims.cyl_idx]])


def _shade(scene: Scene, prims, hits: Hits, params: RenderParams, *, shadows: bool) -> np.ndarray:
    """(N, 3) linear RGB in 0..1 for ray hits."""
    N = len(hits.t)
    albedo = np.tile(_SKY_RGB, (N, 1))
    rng = np.random.default_rng(params.seed)
    gains = 1 + params.color_jitter * rng.standard_normal((prims.n, 3)) * np.array([1.0, 0.6, 0.6])
    fl = hits.prim == -1
    if fl.any():
        x, y = hits.local[fl, 0], hits.local[fl, 1]
        a = scene.arena
        out = np.zeros(int(fl.sum()), bool)
        if scene.kind == "house":
            out = (x < a.xmin) | (x > a.xmax) | (y < a.ymin) | (y > a.ymax)
        col = _floor_material(scene.floor_material, np.asarray(scene.floor_color, float), x, y)
        col[out] = _OUTSIDE_RGB * (1 + 0.08 * _noise(x[out], y[out], 0.02))[:, None]
        albedo[fl] = col
    hit = hits.prim >= 0
    if hit.any():
        pidx = hits.prim[hit]
        tex_of = np.array(["wall" if prims.public_id[p] == WALL_ID else o.texture for p, o in enumerate(prims.objects)])
        base = np.clip(np.array([o.color for o in prims.objects], float) * gains, 0, 255)
        size = np.array([o.size for o in prims.objects], float)
        centre = np.stack([prims.cx, prims.cy], 1)
        face, local = hits.face[hit], hits.local[hit]
        sub = np.zeros((len(pidx), 3))
        ptex = tex_of[pidx]
        for tex in np.unique(ptex):  # one vectorised texture evaluation per texture, not per object
            m = ptex == tex
            q = pidx[m]
            sub[m] = _albedo(str(tex), base[q], size[q], prims.is_cyl[q], q.astype(float), centre[q], face[m],
                             local[m])
        albedo[hit] = sub
    albedo = np.clip(albedo, 0, 255) / 255.0

    ldir = params.light_dir
    lam = np.clip(hits.normal @ ldir, 0, None)
    lit = np.ones(N)
    if shadows and params.shadow_strength > 0:
        cand = (hits.prim != -2) & (lam > 0)
        if cand.any():
            O = hits.point[cand] + hits.normal[cand] * 2e-3
            sh = occluded(O, ldir, _shadow_casters(prims))
            lit[cand] = np.where(sh, 0.0, 1.0)
    # shadows are soft-ish indoors: a shadowed surface keeps (1 - strength) of the direct light
    direct = lam * (1 - params.shadow_strength * (1 - lit))
    # vertical faces get a little less sky light than floors and tops (cheap ambient occlusion)
    amb = params.ambient * (0.8 + 0.2 * np.abs(hits.normal[:, 2]))
    amb = np.where(hits.prim == -2, 1.0, amb)
    return albedo * (amb + params.light_intensity * direct)[:, None]


def _finish(img: np.ndarray, params: RenderParams, k: int, rng: np.random.Generator) -> np.ndarray:
    """Linear (H*k, W*k, 3) -> uint8 sensor image: downsample, white balance, exposure, gamma, vignette, blur,
    noise."""
    if k > 1:
        img = cv2.resize(img.astype(np.float32), (img.shape[1] // k, img.shape[0] // k), interpolation=cv2.INTER_AREA)
    img = img * np.asarray(params.white_balance) * params.exposure
    if params.vignette > 0:
        H, W = img.shape[:2]
        yy, xx = np.mgrid[0:H, 0:W]
        r2 = ((yy - (H - 1) / 2) / (H / 2)) ** 2 + ((xx - (W - 1) / 2) / (W / 2)) ** 2
        img = img * (1 - params.vignette * 0.5 * r2)[..., None]
    img = np.clip(img, 0, 1)
    if params.gamma != 1.0:  # albedos are authored in display units; gamma only perturbs the tone curve
        img = img ** (1.0 / params.gamma)
    if params.blur_sigma > 0.05:
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), params.blur_sigma)
    if params.noise_sigma > 0:
        img = img + params.noise_sigma * rng.standard_normal(img.shape)
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def _render(scene, camera, params, extra, k, shadows):
    cam = scaled_camera(camera, k)
    prims = primitives(scene, extra)
    hits = cast_camera(cam, prims)
    lin = _shade(scene, prims, hits, params, shadows=shadows).reshape(cam.height, cam.width, 3)
    return lin, hits, prims


def render_top(scene: Scene, camera: PinholeCamera, *, randomization: Randomization = None, seed: int = 0,
               extra_objects: tuple[SceneObject, ...] = (), supersample: int = 1, shadows: bool = True) -> np.ndarray:
    """Top-view RGB image, (H, W, 3) uint8. ``extra_objects`` (e.g. the drone) are drawn on top of the scene;
    ``supersample`` k renders k x k rays per pixel (anti-aliasing, k^2 slower)."""
    params = resolve_params(randomization, seed)
    lin, _, _ = _render(scene, camera, params, extra_objects, supersample, shadows)
    return _finish(lin, params, supersample, np.random.default_rng([params.seed, 1]))


def render_fpv(scene: Scene, camera: PinholeCamera, *, randomization: Randomization = None, seed: int = 0,
               extra_objects: tuple[SceneObject, ...] = (), supersample: int = 1, shadows: bool = True,
               max_depth_m: float = FPV_MAX_DEPTH_M) -> tuple[np.ndarray, np.ndarray]:
    """FPV RGB (H, W, 3) uint8 and depth (H, W) float32: metres along the optical axis, 0 where nothing lies
    within ``max_depth_m`` (or where the randomised sensor drops a pixel). Depth is per pixel centre (the
    supersampled RGB does not change it)."""
    params = resolve_params(randomization, seed)
    lin, hits, _ = _render(scene, camera, params, extra_objects, supersample, shadows)
    rgb = _finish(lin, params, supersample, np.random.default_rng([params.seed, 2]))
    if supersample > 1:
        hits = cast_camera(camera, primitives(scene, extra_objects))
    depth = np.where(np.isfinite(hits.t) & (hits.t <= max_depth_m), hits.t, 0.0).reshape(camera.height, camera.width)
    if params.depth_noise > 0 or params.depth_dropout > 0:
        rng = np.random.default_rng([params.seed, 3])
        depth = depth + params.depth_noise * depth ** 2 * rng.standard_normal(depth.shape)
        depth = np.where(rng.random(depth.shape) < params.depth_dropout, 0.0, np.maximum(depth, 0.0))
    return rgb, depth.astype(np.float32)


def render_ids(scene: Scene, camera: PinholeCamera, *, extra_objects: tuple[SceneObject, ...] = ()) -> np.ndarray:
    """(H, W) int32 id of the surface seen through each pixel centre (see module docstring for the codes)."""
    prims = primitives(scene, extra_objects)
    hits = cast_camera(camera, prims)
    ids = np.full(len(hits.t), NONE_ID, np.int32)
    ids[hits.prim == -1] = FLOOR_ID
    hit = hits.prim >= 0
    ids[hit] = prims.public_id[hits.prim[hit]]
    return ids.reshape(camera.height, camera.width)


render_instance_mask = render_ids  # top view: per-pixel object index (same code path; both are pinholes)
render_fpv_ids = render_ids        # FPV: per-pixel object index


def colorize_depth(depth: np.ndarray, max_depth_m: float = 5.0) -> np.ndarray:
    """(H, W) depth -> (H, W, 3) uint8 RGB (turbo colormap, black where depth is 0)."""
    d8 = (np.clip(depth / max_depth_m, 0, 1) * 255).astype(np.uint8)
    rgb = cv2.applyColorMap(d8, cv2.COLORMAP_TURBO)[..., ::-1].copy()
    rgb[depth <= 0] = 0
    return rgb


def with_params(params: RenderParams, **kw) -> RenderParams:
    """A copy of ``params`` with fields replaced (e.g. a new sensor-noise seed per frame)."""
    return replace(params, **kw)

