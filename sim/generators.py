"""Seeded scene generators: ProcTHOR-like houses (planner training) and the paper's flight arena.

Houses: a rectangle of ``size_m`` split by binary space partitioning into rooms; every partition wall gets a
doorway (so every room is reachable: the partition tree is connected by induction), furniture stands against
walls or in the open but never in front of a doorway, and every placement that would cut a room off from the
rest at flight altitude is dropped (checked by flood fill). Each room has its own floor material, drawn as a thin
non-obstacle ``room_floor`` patch object (``Scene`` has one floor material; the patches give the variety).
The whole house fits under one straight-down top camera (``top_camera_for``).

Arena: the paper's ~3 x 3 m VICON-tracked area (``Arena()`` = +-1.5 m) inside a larger lab room, with the
targets of scenario 1 by default and a few distractors. The paper's top-view camera covers ~2 x 2 m of it
(``ARENA_TOP_COVERAGE_M``), so objects near the arena edge are seen only by the FPV camera.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import ndimage

from world.catalogue import DISTRACTORS, HOUSE_FURNITURE, PAPER_TARGETS, kind, make_object
from world.occupancy import footprint_distance, occupancy_grid
from world.scene import Arena, Scene, SceneObject, Shape, Wall

ARENA_HALF_M = 1.5           # paper: "VICON capture area is approximately 3 x 3 m^2"
ARENA_START_XY = (0.0, -1.1)  # where scenarios put the drone by default; generators keep it clear
SCENARIO1_OBJECTS = ("blue_box", "black_box", "fire_extinguisher", "drawer")
FACING_KINDS = ("drawer", "shelf", "heater", "chair", "vacuum_cleaner")  # local +y is their front

WALL_THICKNESS = 0.10
WALL_HEIGHT = 2.5
MIN_ROOM_SIDE = 1.8
DOOR_WIDTH = (1.0, 1.3)
DOOR_KEEPOUT = 0.8  # furniture stays this far from a doorway on both sides

FLOOR_MATERIALS: dict[str, tuple[tuple[int, int, int], ...]] = {
    "wood": ((160, 120, 80), (190, 150, 105), (120, 85, 55)),
    "tiles": ((210, 205, 195), (170, 175, 180), (200, 185, 160)),
    "carpet": ((130, 110, 100), (95, 105, 125), (150, 145, 120)),
    "concrete": ((150, 150, 145), (125, 125, 122)),
    "mat": ((70, 72, 75), (95, 95, 98)),
}
WALL_COLORS = ((205, 200, 190), (225, 222, 215), (190, 200, 205), (215, 205, 185))


class SceneGenerationError(RuntimeError):
    """A generator could not satisfy its constraints (e.g. too many objects for the arena)."""


# ---- houses -----------------------------------------------------------------------------------------------
def generate_house(seed: int, *, n_rooms: int | None = None, size_m: float | tuple[float, float] | None = None,
                   furniture_per_room: tuple[int, int] = (1, 4), target_prob: float = 0.35) -> Scene:
    """A seeded multi-room house centred on the origin.

    n_rooms: 2..8 (default 3..6 drawn from the seed); size_m: side (or (width, depth)) in metres, default
    5..8 m per side. Furniture (``furniture_per_room`` items per room) comes from ``HOUSE_FURNITURE``; with
    probability ``target_prob`` a room also holds one of the paper's targets, so planners see them in training.
    """
    # One generator drawn from in a fixed order (size, rooms, walls and doors, floors, furniture): the same
    # seed gives the same house only as long as that order stays.
    rng = np.random.default_rng(seed)
    W, D = _house_size(rng, size_m)
    n_rooms, strict = _room_count(rng, n_rooms, W, D)
    x0, x1, y0, y1 = -W / 2, W / 2, -D / 2, D / 2
    rooms, splits = _partition(rng, (x0, x1, y0, y1), n_rooms, strict)
    walls, doors = _house_walls(rng, (x0, x1, y0, y1), rooms, splits)
    objects, materials = _room_floors(rng, rooms)
    arena = Arena(xmin=x0, xmax=x1, ymin=y0, ymax=y1, ceiling=WALL_HEIGHT)
    # the most common room floor; ties go to the first name in sorted order (a set alone would let the hash seed pick)
    scene = Scene(kind="house", seed=seed, arena=arena, walls=tuple(walls), objects=tuple(objects),
                  floor_material=max(sorted(set(materials)), key=materials.count), floor_color=(150, 150, 145),
                  wall_boundary=True)
    return _furnish(rng, scene, rooms, doors, furniture_per_room, target_prob)


def _house_size(rng, size_m: float | tuple[float, float] | None) -> tuple[float, float]:
    """(width, depth) [m]: drawn 5..8 m per side, or the caller's."""
    if size_m is None:
        W, D = (float(v) for v in rng.uniform(5.0, 8.0, 2).round(1))
    elif isinstance(size_m, (int, float)):
        W = D = float(size_m)
    else:
        W, D = (float(v) for v in size_m)
    return W, D


def _room_count(rng, n_rooms: int | None, W: float, D: float) -> tuple[int, bool]:
    """(room count, strict): an explicit count must fit or it raises; a drawn one shrinks to what fits."""
    strict = n_rooms is not None
    if n_rooms is None:
        n_rooms = int(rng.integers(3, 7))
    if not 1 <= n_rooms <= 8:
        raise ValueError(f"n_rooms must be in 1..8, got {n_rooms}")
    if min(W, D) < MIN_ROOM_SIDE:
        raise ValueError(f"size_m {W}x{D} is too small; each side must be >= {MIN_ROOM_SIDE} m")
    max_rooms = int((W // MIN_ROOM_SIDE) * (D // MIN_ROOM_SIDE))
    if not strict:  # a drawn room count adapts to the drawn size; an explicit one is the caller's to fix
        n_rooms = min(n_rooms, max_rooms)
    if n_rooms > max_rooms:
        raise ValueError(f"{n_rooms} rooms do not fit in {W}x{D} m (at most {max_rooms}); enlarge size_m")
    return n_rooms, strict


def _partition(rng, rect, n_rooms: int, strict: bool):
    """(rooms, splits) of a BSP partition of ``rect``."""
    for attempt in range(20):  # explicit n_rooms: retry unlucky partitions; default: accept fewer rooms
        try:
            return _bsp_rooms(rng, rect, n_rooms, strict=strict or attempt < 19)
        except SceneGenerationError:
            if attempt == 19:
                raise
    raise AssertionError("unreachable: the last attempt either returns or raises")


def _house_walls(rng, rect, rooms, splits) -> tuple[list[Wall], list[tuple[str, float, float, float]]]:
    """The outer walls and the inner walls along each split line, with door gaps; returns (walls, doors),
    a door being (axis of the wall line, coord, lo, hi) of its gap."""
    x0, x1, y0, y1 = rect
    wall_color = WALL_COLORS[int(rng.integers(len(WALL_COLORS)))]
    walls = [Wall(x0=a, y0=b, x1=c, y1=d, thickness=WALL_THICKNESS, height=WALL_HEIGHT, color=wall_color)
             for a, b, c, d in ((x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0))]
    doors: list[tuple[str, float, float, float]] = []
    for axis, coord, lo, hi in splits:
        gaps = _choose_doors(rng, rooms, axis, coord)
        doors += [(axis, coord, g0, g1) for g0, g1 in gaps]
        for p0, p1 in _subtract_intervals((lo, hi), gaps):
            if p1 - p0 < 0.05:
                continue
            # the wall box extends thickness/2 past its ends (as_box); pull the ends back so gaps keep their width
            p0i = p0 if p0 <= lo + 1e-9 else p0 + WALL_THICKNESS / 2
            p1i = p1 if p1 >= hi - 1e-9 else p1 - WALL_THICKNESS / 2
            if p1i - p0i < 0.02:
                continue
            seg = (coord, p0i, coord, p1i) if axis == "x" else (p0i, coord, p1i, coord)
            walls.append(Wall(x0=seg[0], y0=seg[1], x1=seg[2], y1=seg[3], thickness=WALL_THICKNESS,
                              height=WALL_HEIGHT, color=wall_color))
    return walls, doors


def _room_floors(rng, rooms) -> tuple[list[SceneObject], list[str]]:
    """One floor patch per room (material and colour drawn); returns (patches, materials)."""
    objects: list[SceneObject] = []
    materials = []
    for i, (rx0, rx1, ry0, ry1) in enumerate(rooms):
        mat = str(rng.choice(["wood", "tiles", "carpet", "concrete"]))
        materials.append(mat)
        cols = FLOOR_MATERIALS[mat]
        objects.append(SceneObject(
            id=f"room_{i}", category="room_floor", x=(rx0 + rx1) / 2, y=(ry0 + ry1) / 2,
            size=(rx1 - rx0, ry1 - ry0, 0.002), color=cols[int(rng.integers(len(cols)))], texture=f"floor:{mat}",
            obstacle=False))
    return objects, materials


def _furnish(rng, scene: Scene, rooms, doors, furniture_per_room: tuple[int, int], target_prob: float) -> Scene:
    """``scene`` with furniture (and sometimes a target) placed in every room; an obstacle that would cut
    the rooms apart is left out."""
    objects = list(scene.objects)
    counts: dict[str, int] = {}
    for room in rooms:
        n = int(rng.integers(furniture_per_room[0], furniture_per_room[1] + 1))
        names = list(rng.choice(HOUSE_FURNITURE, size=n, replace=True))
        if rng.random() < target_prob:
            names.append(str(rng.choice([t for t in PAPER_TARGETS if t not in ("drawer", "person")])))
        for name in names:
            obj = _place_in_room(rng, name, room, objects, doors, counts)
            if obj is None:
                continue
            trial = scene.with_objects(objects + [obj])
            if obj.obstacle and not rooms_connected(trial, rooms):
                continue
            objects.append(obj)
            counts[obj.category] = counts.get(obj.category, 0) + 1
        scene = scene.with_objects(objects)
    return scene


def house_rooms(scene: Scene) -> list[tuple[float, float, float, float]]:
    """Room rectangles (xmin, xmax, ymin, ymax) of a generated house, read from its ``room_floor`` patches."""
    return [(o.x - o.size[0] / 2, o.x + o.size[0] / 2, o.y - o.size[1] / 2, o.y + o.size[1] / 2)
            for o in scene.objects if o.category == "room_floor"]


def rooms_connected(scene: Scene, rooms: Sequence[tuple[float, float, float, float]] | None = None, *,
                    z_flight: float = 1.0, inflate_m: float = 0.25, resolution_m: float = 0.1) -> bool:
    """Whether one connected free region of the flight-altitude occupancy grid touches every room."""
    rooms = house_rooms(scene) if rooms is None else rooms
    grid = occupancy_grid(scene, z_flight=z_flight, resolution_m=resolution_m, inflate_m=inflate_m)
    labels, n = ndimage.label(grid.free, structure=np.ones((3, 3)))
    if n == 0:
        return False
    per_room = []
    for rx0, rx1, ry0, ry1 in rooms:
        r0, c0 = grid.world_to_cell(np.array([rx0, ry1]))
        r1, c1 = grid.world_to_cell(np.array([rx1, ry0]))
        patch = labels[max(r0, 0):r1 + 1, max(c0, 0):c1 + 1]
        per_room.append(set(np.unique(patch[patch > 0]).tolist()))
    if any(not s for s in per_room):
        return False
    return bool(set.intersection(*per_room))


def _bsp_rooms(rng, rect, n_rooms, strict=True):
    rooms = [rect]
    splits = []
    for _ in range(n_rooms - 1):
        order = sorted(range(len(rooms)), key=lambda i: -(rooms[i][1] - rooms[i][0]) * (rooms[i][3] - rooms[i][2]))
        for i in order:
            x0, x1, y0, y1 = rooms[i]
            w, d = x1 - x0, y1 - y0
            axis = "x" if (w > d or (w == d and rng.random() < 0.5)) else "y"  # "x": split at an x coordinate
            length = w if axis == "x" else d
            if length < 2 * MIN_ROOM_SIDE:
                axis = "y" if axis == "x" else "x"
                length = w if axis == "x" else d
                if length < 2 * MIN_ROOM_SIDE:
                    continue
            lo = max(0.35, MIN_ROOM_SIDE / length)
            f = rng.uniform(lo, 1 - lo)
            if axis == "x":
                c = round(x0 + f * w, 1)
                rooms[i:i + 1] = [(x0, c, y0, y1), (c, x1, y0, y1)]
                splits.append(("x", c, y0, y1))
            else:
                c = round(y0 + f * d, 1)
                rooms[i:i + 1] = [(x0, x1, y0, c), (x0, x1, c, y1)]
                splits.append(("y", c, x0, x1))
            break
        else:
            if not strict:
                break
            raise SceneGenerationError(f"could not split into {n_rooms} rooms of side >= {MIN_ROOM_SIDE} m")
    return rooms, splits


def _choose_doors(rng, rooms, axis, coord):
    """Door gaps (lo, hi) on the wall line ``axis = coord``: one per wall, sometimes two, each between two rooms."""
    eps = 1e-6
    if axis == "x":
        side_a = [(r[2], r[3]) for r in rooms if abs(r[1] - coord) < eps]
        side_b = [(r[2], r[3]) for r in rooms if abs(r[0] - coord) < eps]
    else:
        side_a = [(r[0], r[1]) for r in rooms if abs(r[3] - coord) < eps]
        side_b = [(r[0], r[1]) for r in rooms if abs(r[2] - coord) < eps]
    spans = []
    for a0, a1 in side_a:
        for b0, b1 in side_b:
            lo, hi = max(a0, b0) + 0.15, min(a1, b1) - 0.15  # keep doors off the corners
            if hi - lo >= DOOR_WIDTH[0]:
                spans.append((lo, hi))
    if not spans:
        raise SceneGenerationError(f"no room pair wide enough for a door on wall {axis}={coord}")
    # Every elementary interval between room corners borders one room on each side; a door in any of them joins
    # the two halves of this partition, which is all connectivity needs. Pick one; sometimes add a second.
    order = rng.permutation(len(spans))
    gaps = []
    for k in order[: 1 + int(len(spans) > 1 and rng.random() < 0.3)]:
        lo, hi = spans[k]
        width = min(rng.uniform(*DOOR_WIDTH), hi - lo)
        start = lo + rng.random() * max(0.0, hi - lo - width)  # == uniform(lo, hi - width), safe at width == hi - lo
        gaps.append((start, start + width))
    return sorted(gaps)


def _subtract_intervals(span, gaps):
    out, cur = [], span[0]
    for g0, g1 in sorted(gaps):
        if g0 > cur:
            out.append((cur, g0))
        cur = max(cur, g1)
    if cur < span[1]:
        out.append((cur, span[1]))
    return out


def _place_in_room(rng, name, room, placed, doors, counts, tries: int = 25):
    k = kind(name)
    rx0, rx1, ry0, ry1 = room
    inner = WALL_THICKNESS / 2 + 0.02
    for _ in range(tries):
        against_wall = k.role == "furniture" or name in ("drawer", "heater") or rng.random() < 0.4
        probe = make_object(name, "probe", 0, 0, 0, rng)
        L, Wd = probe.size[0], probe.size[1]
        if against_wall:
            side = int(rng.integers(4))  # 0: -y wall, 1: +x, 2: +y, 3: -x; local +y (the front) faces the room
            # object local x (length) runs along the wall, local y into the room
            yaw_along = [0.0, math.pi / 2, math.pi, -math.pi / 2][side]
            half_along, half_depth = L / 2, Wd / 2
            if side in (0, 2):
                lo, hi = rx0 + inner + half_along, rx1 - inner - half_along
                if hi <= lo:
                    continue
                x = rng.uniform(lo, hi)
                y = (ry0 + inner + half_depth) if side == 0 else (ry1 - inner - half_depth)
            else:
                lo, hi = ry0 + inner + half_along, ry1 - inner - half_along
                if hi <= lo:
                    continue
                y = rng.uniform(lo, hi)
                x = (rx1 - inner - half_depth) if side == 1 else (rx0 + inner + half_depth)
            yaw = yaw_along if probe.shape is Shape.BOX else 0.0
        else:
            r = probe.radius
            if rx1 - rx0 < 2 * r + 0.4 or ry1 - ry0 < 2 * r + 0.4:
                continue
            x = rng.uniform(rx0 + r + 0.2, rx1 - r - 0.2)
            y = rng.uniform(ry0 + r + 0.2, ry1 - r - 0.2)
            yaw = float(rng.uniform(-math.pi, math.pi))
        idx = counts.get(k.key, 0)
        obj = make_object(name, f"{k.key}_{idx}", x, y, yaw, rng, size=probe.size)
        poly = obj.footprint_polygon(16)
        if not _inside(poly, (rx0 + inner - 1e-6, rx1 - inner + 1e-6, ry0 + inner - 1e-6, ry1 - inner + 1e-6)):
            continue
        if any(o.category != "room_floor" and (footprint_distance(o, poly).min() < 0.05
               or footprint_distance(obj, np.array([[o.x, o.y]]))[0] < 0.05) for o in placed):
            continue
        if _near_door(poly, doors):
            continue
        return obj
    return None


def _inside(poly, rect):
    x0, x1, y0, y1 = rect
    return bool((poly[:, 0] >= x0).all() and (poly[:, 0] <= x1).all() and (poly[:, 1] >= y0).all()
                and (poly[:, 1] <= y1).all())


def _near_door(poly, doors):
    for axis, coord, g0, g1 in doors:
        a = 0 if axis == "x" else 1  # coordinate across the wall line
        b = 1 - a
        across = np.abs(poly[:, a] - coord)
        along_lo, along_hi = poly[:, b].min(), poly[:, b].max()
        if across.min() < DOOR_KEEPOUT and along_hi > g0 - 0.2 and along_lo < g1 + 0.2:
            return True
    return False


# ---- flight arena -----------------------------------------------------------------------------------------
def generate_arena(seed: int, *, objects: Sequence[str | SceneObject] | None = None, n_distractors: int = 3,
                   floor_material: str | None = None,
                   keep_clear: Sequence[tuple[float, float, float]] = ((*ARENA_START_XY, 0.45),),
                   min_gap_m: float = 0.35) -> Scene:
    """A seeded flight-arena scene like the paper's: the ~3 x 3 m tracked area inside a larger lab room.

    objects: catalogue names (placed at random) and/or ready ``SceneObject``s (kept where they are); default
    the scenario-1 set (blue box, black box, fire extinguisher, drawer). n_distractors: extra clutter from
    ``DISTRACTORS``. keep_clear: discs (x, y, r) kept free of objects (default: the drone's start).
    min_gap_m: free space kept between obstacle footprints so the drone can pass (checked on bounding circles).
    """
    rng = np.random.default_rng(seed)
    arena = Arena(xmin=-ARENA_HALF_M, xmax=ARENA_HALF_M, ymin=-ARENA_HALF_M, ymax=ARENA_HALF_M, ceiling=2.5)
    floor_material = floor_material or str(rng.choice(["mat", "concrete", "mat", "tiles", "wood"]))
    if floor_material not in FLOOR_MATERIALS:
        raise ValueError(f"unknown floor_material {floor_material!r}; choose one of {sorted(FLOOR_MATERIALS)}")
    floor_cols = FLOOR_MATERIALS[floor_material]
    # the lab room around the tracked area: walls (or black safety curtains) 0.6-1.4 m beyond it
    half = ARENA_HALF_M + float(rng.uniform(0.6, 1.4))
    wcol = ((40, 40, 44), (215, 212, 205), (185, 190, 195))[int(rng.integers(3))]
    walls = tuple(Wall(x0=a, y0=b, x1=c, y1=d, thickness=0.1, height=3.0, color=wcol)
                  for a, b, c, d in ((-half, -half, half, -half), (half, -half, half, half),
                                     (half, half, -half, half), (-half, half, -half, -half)))

    wanted = list(SCENARIO1_OBJECTS if objects is None else objects)
    fixed = [o for o in wanted if isinstance(o, SceneObject)]
    names = [o for o in wanted if not isinstance(o, SceneObject)]
    for attempt in range(20):  # restart the whole layout (with fresh distractors) a few times before giving up
        extra = [str(n) for n in rng.choice(DISTRACTORS, size=n_distractors,
                                            replace=n_distractors > len(DISTRACTORS))] if n_distractors else []
        todo = sorted(names + extra, key=lambda n: -max(kind(n).size_max[:2]))  # big things first
        placed = _place_in_arena(rng, arena, todo, fixed, keep_clear, min_gap_m)
        if placed is not None:
            break
    else:
        raise SceneGenerationError(f"could not place {names} in the arena; ask for fewer objects or a smaller "
                                   f"min_gap_m (now {min_gap_m})")
    return Scene(kind="arena", seed=seed, arena=arena, walls=walls, objects=tuple(placed),
                 floor_material=floor_material, floor_color=floor_cols[int(rng.integers(len(floor_cols)))],
                 wall_boundary=True)


def _place_in_arena(rng, arena, names, fixed, keep_clear, min_gap_m, tries: int = 150):
    placed: list[SceneObject] = list(fixed)
    counts: dict[str, int] = {}
    for o in fixed:
        counts[o.category] = counts.get(o.category, 0) + 1
    inner = (arena.xmin + 0.1, arena.xmax - 0.1, arena.ymin + 0.1, arena.ymax - 0.1)
    for name in names:
        k = kind(name)
        for _ in range(tries):
            probe = make_object(k.key, "probe", 0, 0, 0, rng)
            r = probe.radius
            x, y = rng.uniform(arena.xmin + 0.1, arena.xmax - 0.1), rng.uniform(arena.ymin + 0.1, arena.ymax - 0.1)
            if any(math.hypot(x - cx, y - cy) < cr + r for cx, cy, cr in keep_clear):
                continue
            yaw = float(rng.uniform(-math.pi, math.pi))
            if k.key in FACING_KINDS:  # things with a front (drawer fronts, book spines) face the arena centre
                yaw = math.atan2(x, -y) + float(rng.uniform(-0.5, 0.5)) if math.hypot(x, y) > 1e-6 else yaw
            obj = make_object(k.key, f"{k.key}_{counts.get(k.key, 0)}", x, y, yaw, rng, size=probe.size)
            poly = obj.footprint_polygon(16)
            if not _inside(poly, inner):
                continue
            if any(_footprint_gap(obj, o) < (min_gap_m if (obj.obstacle and o.obstacle) else 0.05) for o in placed):
                continue
            placed.append(obj)
            counts[k.key] = counts.get(k.key, 0) + 1
            break
        else:
            return None
    return placed


def _footprint_gap(a: SceneObject, b: SceneObject) -> float:
    """Horizontal gap (m) between two footprints (polygon approximation; < 0 when they overlap)."""
    pa, pb = a.footprint_polygon(24), b.footprint_polygon(24)
    inside = footprint_distance(a, pb).min() < 0 or footprint_distance(b, pa).min() < 0
    if inside:
        return -1.0
    # densify edges so the vertex-to-footprint distance approximates the true segment distance
    def dense(p):
        q = np.roll(p, -1, 0)
        t = np.linspace(0, 1, 8, endpoint=False)[:, None, None]
        return (p[None] * (1 - t) + q[None] * t).reshape(-1, 2)
    return float(min(footprint_distance(a, dense(pb)).min(), footprint_distance(b, dense(pa)).min()))


def generate(kind_name: str, seed: int, **kw) -> Scene:
    """``generate('house', 3)`` / ``generate('arena', 3)``."""
    if kind_name == "house":
        return generate_house(seed, **kw)
    if kind_name == "arena":
        return generate_arena(seed, **kw)
    raise ValueError(f"unknown scene kind {kind_name!r}; use 'house' or 'arena'")
