"""Catalogue of object kinds: every object the paper names, plus distractors and house furniture.

A kind is the recipe for a :class:`world.scene.SceneObject`: names a person may use for it, shape, a size range,
colours, a procedural texture (drawn by :mod:`sim.render`), and flags. ``make_object`` samples one instance.

Sizes are ``(length, width, height)`` in metres for boxes and ``(diameter, diameter, height)`` for vertical
cylinders, matching ``SceneObject.size``. Objects the paper's VICON tracks (the targets) default to
``tracked=True``; distractors and furniture to ``False``.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from world.scene import SceneObject, Shape


class UnknownObjectKind(KeyError):
    """Raised for a kind name that is not in the catalogue (the message lists the known ones)."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0])


class ObjectKind(BaseModel):
    """Recipe for one kind of object."""

    model_config = ConfigDict(frozen=True)

    key: str = Field(description="catalogue key, also SceneObject.category")
    display_name: str
    aliases: tuple[str, ...] = Field(default=(), description="paraphrases a person may type, lower case")
    shape: Shape = Shape.BOX
    size_min: tuple[float, float, float]
    size_max: tuple[float, float, float]
    colors: tuple[tuple[int, int, int], ...] = Field(description="RGB choices; one is picked per instance")
    texture: str = "plain"
    obstacle: bool = True
    landing_site: bool = False
    tracked: bool = False
    z0: float = 0.0
    role: str = Field(default="distractor", description="target | distractor | furniture | floor")
    color_jitter: float = Field(default=0.06, description="relative per-instance brightness jitter")

    def names(self) -> tuple[str, ...]:
        """Every name this kind answers to: key, display name and aliases (lower case)."""
        out = [self.key, self.key.replace("_", " "), self.display_name.lower(), *self.aliases]
        return tuple(dict.fromkeys(n.lower() for n in out))


def _k(key: str, display: str, aliases: tuple[str, ...], shape: Shape, smin, smax, colors, texture="plain",
       **kw) -> ObjectKind:
    return ObjectKind(key=key, display_name=display, aliases=aliases, shape=shape, size_min=smin, size_max=smax,
                      colors=colors, texture=texture, **kw)


B, C = Shape.BOX, Shape.CYLINDER
_TARGET = dict(role="target", tracked=True)

_KINDS: list[ObjectKind] = [
    # ---- the paper's named targets -------------------------------------------------------------------------
    _k("blue_box", "blue box", ("blue cube", "blue crate", "blue container", "the blue one"), B,
       (0.30, 0.30, 0.30), (0.45, 0.45, 0.45), ((35, 75, 200), (30, 90, 215)), "plain", **_TARGET),
    _k("black_box", "black box", ("black cube", "black crate", "dark box", "black container"), B,
       (0.30, 0.30, 0.30), (0.45, 0.45, 0.45), ((28, 28, 32),), "plain", **_TARGET),
    _k("fire_extinguisher", "fire extinguisher", ("extinguisher", "red cylinder", "fire extinguisher canister",
       "red extinguisher"), C, (0.15, 0.15, 0.50), (0.20, 0.20, 0.65), ((200, 25, 25), (215, 35, 30)), "label",
       **_TARGET),
    _k("drawer", "chest of drawers", ("drawers", "chest", "dresser", "cabinet", "drawer unit", "chest of drawers"),
       B, (0.70, 0.42, 0.80), (0.90, 0.50, 1.10), ((150, 105, 65), (185, 150, 110), (235, 235, 230)), "drawers",
       **_TARGET),
    _k("briefcase", "briefcase", ("suitcase", "case", "bag", "attache case", "luggage", "portfolio"), B,
       (0.42, 0.12, 0.32), (0.50, 0.16, 0.38), ((70, 45, 25), (25, 25, 25), (110, 70, 35)), "fabric", **_TARGET),
    _k("vacuum_cleaner", "vacuum cleaner", ("vacuum", "hoover", "vac", "upright vacuum", "cleaner"), B,
       (0.26, 0.24, 0.95), (0.32, 0.28, 1.10), ((230, 180, 30), (150, 40, 160), (200, 200, 205)), "plain",
       **_TARGET),
    _k("heater", "heater", ("radiator", "space heater", "oil heater", "electric heater", "fan heater"), B,
       (0.50, 0.20, 0.55), (0.70, 0.26, 0.70), ((235, 235, 230), (210, 210, 215)), "stripes", **_TARGET),
    _k("water_can", "water can", ("watering can", "water jug", "water bottle", "jerrycan", "water container",
       "can"), C, (0.22, 0.22, 0.30), (0.30, 0.30, 0.45), ((60, 140, 210), (40, 160, 90)), "plain", **_TARGET),
    _k("landing_site", "landing pad", ("landing site", "landing pad", "helipad", "landing zone", "landing spot",
       "landing area", "pad", "h pad"), B, (0.60, 0.60, 0.01), (0.80, 0.80, 0.01), ((45, 45, 50), (30, 70, 40)),
       "helipad", obstacle=False, landing_site=True, role="target", tracked=True),
    _k("person", "person", ("human", "man", "woman", "someone", "people", "casualty", "victim", "patient",
       "injured person"), C, (0.42, 0.42, 1.60), (0.50, 0.50, 1.85),
       ((40, 60, 140), (150, 40, 40), (60, 110, 60), (90, 90, 90)), "person", **_TARGET),
    _k("medical_bag", "medical bag", ("first aid kit", "medkit", "med kit", "medical kit", "first-aid bag",
       "medic bag", "aid kit"), B, (0.36, 0.22, 0.22), (0.45, 0.28, 0.28), ((200, 30, 35), (30, 140, 60)), "cross",
       **_TARGET),
    # ---- distractors (the arena's clutter) ------------------------------------------------------------------
    _k("chair", "chair", ("seat", "stool", "office chair"), B, (0.42, 0.42, 0.80), (0.52, 0.52, 1.00),
       ((120, 80, 45), (40, 40, 45), (170, 170, 175)), "wood"),
    _k("table", "table", ("desk", "workbench", "dining table"), B, (0.80, 0.60, 0.72), (1.40, 0.90, 0.78),
       ((160, 115, 70), (200, 200, 195), (90, 60, 40)), "wood", role="furniture"),
    _k("shelf", "shelf", ("bookshelf", "shelving", "rack", "bookcase"), B, (0.70, 0.30, 1.40), (1.20, 0.40, 1.90),
       ((150, 110, 70), (225, 225, 220), (80, 80, 85)), "books", role="furniture"),
    _k("plant", "plant", ("potted plant", "houseplant", "pot plant", "tree", "flower pot"), C,
       (0.30, 0.30, 0.60), (0.50, 0.50, 1.30), ((50, 120, 50), (70, 140, 60)), "leaves"),
    _k("bin", "bin", ("trash can", "waste bin", "dustbin", "rubbish bin", "garbage can"), C, (0.28, 0.28, 0.40),
       (0.36, 0.36, 0.60), ((90, 90, 95), (40, 40, 40), (60, 100, 170)), "plain"),
    _k("red_box", "red box", ("red cube", "red crate"), B, (0.30, 0.30, 0.30), (0.45, 0.45, 0.45),
       ((200, 40, 35),), "plain"),
    _k("green_box", "green box", ("green cube", "green crate"), B, (0.30, 0.30, 0.30), (0.45, 0.45, 0.45),
       ((45, 160, 60),), "plain"),
    _k("yellow_box", "yellow box", ("yellow cube", "yellow crate"), B, (0.30, 0.30, 0.30), (0.45, 0.45, 0.45),
       ((225, 200, 40),), "plain"),
    _k("white_box", "white box", ("white cube", "white crate"), B, (0.30, 0.30, 0.30), (0.45, 0.45, 0.45),
       ((235, 235, 235),), "plain"),
    _k("cardboard_box", "cardboard box", ("carton", "brown box", "package", "parcel"), B, (0.35, 0.30, 0.25),
       (0.60, 0.45, 0.45), ((175, 135, 90),), "noise"),
    # ---- house furniture (planner-training houses) ---------------------------------------------------------
    _k("sofa", "sofa", ("couch", "settee"), B, (1.60, 0.80, 0.80), (2.20, 0.95, 0.90),
       ((90, 90, 110), (130, 60, 50), (70, 100, 80), (160, 150, 130)), "fabric", role="furniture"),
    _k("bed", "bed", ("double bed", "single bed"), B, (1.90, 0.90, 0.50), (2.10, 1.60, 0.60),
       ((220, 215, 200), (150, 170, 200), (200, 170, 170)), "fabric", role="furniture"),
    _k("wardrobe", "wardrobe", ("closet", "armoire", "cupboard"), B, (1.00, 0.55, 1.90), (1.60, 0.65, 2.20),
       ((170, 130, 90), (230, 230, 225), (90, 65, 45)), "drawers", role="furniture"),
    _k("counter", "kitchen counter", ("counter", "worktop", "kitchen unit"), B, (1.20, 0.60, 0.90),
       (2.40, 0.65, 0.95), ((230, 230, 228), (120, 120, 125), (180, 160, 130)), "drawers", role="furniture"),
    _k("fridge", "fridge", ("refrigerator", "freezer"), B, (0.60, 0.62, 1.70), (0.75, 0.70, 1.90),
       ((235, 235, 238), (170, 172, 178)), "plain", role="furniture"),
    _k("tv_stand", "tv stand", ("tv", "television", "media unit"), B, (1.00, 0.40, 0.50), (1.60, 0.45, 0.60),
       ((40, 40, 42), (150, 110, 70)), "wood", role="furniture"),
    _k("lamp", "floor lamp", ("lamp", "standing lamp"), C, (0.25, 0.25, 1.40), (0.35, 0.35, 1.70),
       ((235, 225, 190), (60, 60, 60)), "plain"),
    _k("rug", "rug", ("carpet", "mat"), B, (1.20, 0.80, 0.01), (2.20, 1.60, 0.01),
       ((150, 50, 50), (60, 80, 140), (190, 170, 120), (90, 120, 90)), "checker", obstacle=False, role="floor"),
]

CATALOGUE: dict[str, ObjectKind] = {k.key: k for k in _KINDS}

#: Kinds the paper names as targets (in the order the paper introduces them).
PAPER_TARGETS: tuple[str, ...] = ("blue_box", "black_box", "fire_extinguisher", "drawer", "briefcase",
                                  "vacuum_cleaner", "heater", "water_can", "landing_site", "person", "medical_bag")
#: Clutter for flight-arena scenes.
DISTRACTORS: tuple[str, ...] = ("chair", "table", "shelf", "plant", "bin", "red_box", "green_box", "yellow_box",
                                "white_box", "cardboard_box")
#: Furniture for houses (placed against walls).
HOUSE_FURNITURE: tuple[str, ...] = ("sofa", "bed", "wardrobe", "counter", "fridge", "tv_stand", "shelf", "table",
                                    "chair", "plant", "lamp", "bin", "drawer", "heater")


def kind(name: str) -> ObjectKind:
    """Look a kind up by key or by any of its names ('suitcase' -> briefcase). Raises UnknownObjectKind."""
    key = name.strip().lower()
    if key in CATALOGUE:
        return CATALOGUE[key]
    hit = resolve_name(key)
    if hit is None:
        raise UnknownObjectKind(f"unknown object kind {name!r}; known kinds: {sorted(CATALOGUE)}")
    return CATALOGUE[hit]


def resolve_name(text: str) -> str | None:
    """Catalogue key for a free-text name ('the hoover', 'landing pad'); longest matching name wins; None if none.

    Only a convenience for tests and generators; the agent's grounding works from pixels, not from this table.
    """
    t = " ".join(text.strip().lower().replace("_", " ").split())
    for prefix in ("the ", "a ", "an "):
        if t.startswith(prefix):
            t = t[len(prefix):]
    best, best_len = None, 0
    for k in _KINDS:
        for n in k.names():
            if (t == n or f" {n} " in f" {t} ") and len(n) > best_len:
                best, best_len = k.key, len(n)
    return best


def make_object(kind_name: str, id: str, x: float, y: float, yaw: float, rng: np.random.Generator, *,
                tracked: bool | None = None, size: tuple[float, float, float] | None = None) -> SceneObject:
    """Sample one instance of ``kind_name`` standing at world ``(x, y)`` with heading ``yaw`` (rad).

    ``rng`` draws the size (uniform in the kind's range, cylinders keep a circular footprint) and the colour;
    ``tracked`` overrides the kind's motion-capture default; ``size`` overrides the sampled size.
    """
    k = kind(kind_name)
    lo, hi = np.array(k.size_min), np.array(k.size_max)
    s = lo + (hi - lo) * rng.random(3)
    if k.shape is Shape.CYLINDER:
        s[1] = s[0]
    if size is not None:
        s = np.asarray(size, float)
    base = np.array(k.colors[int(rng.integers(len(k.colors)))], float)
    color = np.clip(base * (1 + k.color_jitter * rng.standard_normal()), 0, 255).round().astype(int)
    return SceneObject(
        id=id, category=k.key, aliases=k.names(), shape=k.shape, x=float(x), y=float(y),
        yaw=float(yaw) if k.shape is Shape.BOX else 0.0, size=tuple(float(v) for v in s), z0=k.z0,
        color=tuple(int(v) for v in color), texture=k.texture, obstacle=k.obstacle, landing_site=k.landing_site,
        tracked=k.tracked if tracked is None else tracked,
    )
