"""Grid maps as scenes: the map styles real grid maps have (mazes, room grids, warehouses, caves), seeded.

A grid map is an (H, W) bool array, True = blocked, row 0 = the +y edge (as an image reads). ``grid_to_scene``
turns one into a house-kind ``Scene`` whose walls are the blocked cells (merged into rectangles, so a maze is a
few hundred boxes, not thousands), drawn by the project's top-view renderer like the training houses. MovingAI
benchmark maps (``bench/movingai.py``) go through the same function, so the planner trains and is tested on one
geometry.

Scale: one (pooled) grid cell is ``cell_m`` metres (>= 1.1 m) and a whole number of planner pixels: the grid is
padded with blocked cells, centred, to 16, 32 or 64 cells a side (1 cell = 4, 2 or 1 pixels of the 64-pixel
top view). Together these keep a one-cell corridor open under the planner's 0.25 m obstacle inflation (the pixel
centres in it lie >= 0.45 m from its sides), so the inflated map the planner plans in has the grid's
connectivity. Without them it does not: in a 7 m square the one- and two-cell corridors of a 32-cell map close
altogether, and at 1.3 pixels per cell a one-cell gap lands on a pixel centre 0.08 m from a wall.

Styles (each keeps only its largest 8-connected free component, so every free cell is reachable):
  maze       recursive-backtracker maze, corridors ``c`` cells wide, walls 1 cell (MovingAI maze-S-S-c); a few
             extra openings make loops. Corridors span >= 2 planner pixels.
  rooms      a lattice of square rooms, 1-cell walls, 1-2 cell doors on a spanning tree plus extra doors
             (MovingAI room-S-S-r).
  warehouse  rows of shelf blocks (1-2 cells deep) with aisles of 1-3 cells and cross aisles, a free margin,
             a few pallets in the aisles.
  cave       cellular automaton (random fill, the 4-5 rule), border closed.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

MAP_STYLES = ("maze", "rooms", "warehouse", "cave")
CELL_M = 1.2                 # metres per grid cell for maps that do not say (MovingAI maps)
CELL_M_RANGE = (1.1, 1.5)    # training draws the scale; below ~1.05 m a one-cell corridor can close
MAX_CELLS = 64               # the top-view planner's grid
WALL_HEIGHT_M = 2.5
STYLE_WALL_COLORS = {
    "maze": ((205, 200, 190), (190, 200, 205), (120, 120, 125)),
    "rooms": ((225, 222, 215), (215, 205, 185), (200, 196, 188)),
    "warehouse": ((210, 120, 40), (40, 80, 160), (90, 90, 95)),   # pallet-rack orange / blue / grey
    "cave": ((110, 95, 80), (90, 85, 80), (140, 120, 95)),
}
FLOORS = (("concrete", (150, 150, 145)), ("concrete", (125, 125, 122)), ("tiles", (200, 185, 160)),
          ("wood", (170, 130, 90)), ("mat", (95, 95, 98)))


class MapStyleError(ValueError):
    """An unknown map style or an unusable grid (the message lists what is accepted)."""


# ---- grid -> scene ---------------------------------------------------------------------------------------
def pool_blocked(blocked: np.ndarray, max_cells: int) -> np.ndarray:
    """Max-pool by the smallest integer factor that brings both sides to <= max_cells (walls stay closed)."""
    f = max(1, math.ceil(max(blocked.shape) / max_cells))
    if f == 1:
        return blocked
    h, w = math.ceil(blocked.shape[0] / f) * f, math.ceil(blocked.shape[1] / f) * f
    pad = np.ones((h, w), bool)  # padding outside the map counts as blocked
    pad[:blocked.shape[0], :blocked.shape[1]] = blocked
    return pad.reshape(h // f, f, w // f, f).any(axis=(1, 3))


def pad_to_pixel_grid(grid: np.ndarray, max_cells: int = MAX_CELLS) -> np.ndarray:
    """Centre ``grid`` (sides <= max_cells) in a blocked square of max_cells / k cells, k the largest power of
    two that fits, so every cell covers k x k planner pixels."""
    side = max(grid.shape)
    k = 1
    while side * 2 * k <= max_cells:
        k *= 2
    n = max_cells // k
    out = np.ones((n, n), bool)
    r0, c0 = (n - grid.shape[0]) // 2, (n - grid.shape[1]) // 2
    out[r0:r0 + grid.shape[0], c0:c0 + grid.shape[1]] = grid
    return out


def blocked_rectangles(grid: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Cover the blocked cells with disjoint rectangles (r0, r1, c0, c1), half-open: each row run grows down
    while the rows below repeat it exactly."""
    grid = np.asarray(grid, bool)
    used = np.zeros_like(grid)
    rects = []
    h, w = grid.shape
    for r in range(h):
        c = 0
        while c < w:
            if not grid[r, c] or used[r, c]:
                c += 1
                continue
            c0 = c
            while c < w and grid[r, c] and not used[r, c]:
                c += 1
            r1 = r + 1
            while r1 < h and grid[r1, c0:c].all() and not used[r1, c0:c].any():
                r1 += 1
            used[r:r1, c0:c] = True
            rects.append((r, r1, c0, c))
    return rects


def grid_to_scene(blocked: np.ndarray, *, cell_m: float = CELL_M, seed: int = 0, max_cells: int = MAX_CELLS,
                  wall_color: tuple[int, int, int] = (200, 196, 188),
                  floor: tuple[str, tuple[int, int, int]] = ("wood", (170, 130, 90))):
    """A house-kind Scene whose walls are the blocked cells of ``blocked``, pooled to <= ``max_cells`` a side and
    padded to whole planner pixels per cell (``pad_to_pixel_grid``)."""
    from world.scene import Arena, Scene, Wall

    blocked = np.asarray(blocked, bool)
    if blocked.ndim != 2 or min(blocked.shape) < 2:
        raise MapStyleError(f"a grid map needs at least 2 x 2 cells, got shape {blocked.shape}")
    grid = pad_to_pixel_grid(pool_blocked(blocked, max_cells), max_cells)
    if cell_m <= 0:
        raise MapStyleError(f"cell_m must be > 0, got {cell_m}")
    h, w = grid.shape
    W, D = w * cell_m, h * cell_m
    walls = []
    for r0, r1, c0, c1 in blocked_rectangles(grid):
        xa, xb = -W / 2 + c0 * cell_m, -W / 2 + c1 * cell_m
        ya, yb = D / 2 - r1 * cell_m, D / 2 - r0 * cell_m
        # Wall.as_box grows the segment by thickness/2 at each end: run it along the longer side, ends pulled in
        if xb - xa >= yb - ya:
            t, yc = yb - ya, (ya + yb) / 2
            walls.append(Wall(x0=xa + t / 2, y0=yc, x1=xb - t / 2 + 1e-6, y1=yc, thickness=t,
                              height=WALL_HEIGHT_M, color=wall_color))
        else:
            t, xc = xb - xa, (xa + xb) / 2
            walls.append(Wall(x0=xc, y0=ya + t / 2, x1=xc, y1=yb - t / 2 + 1e-6, thickness=t,
                              height=WALL_HEIGHT_M, color=wall_color))
    return Scene(kind="house", seed=seed, walls=tuple(walls), floor_material=floor[0], floor_color=floor[1],
                 arena=Arena(xmin=-W / 2, xmax=W / 2, ymin=-D / 2, ymax=D / 2, ceiling=WALL_HEIGHT_M))


def keep_largest_free_component(blocked: np.ndarray) -> np.ndarray:
    """Block every free cell outside the largest 8-connected free component."""
    labels, n = ndimage.label(~blocked, structure=np.ones((3, 3)))
    if n <= 1:
        return blocked
    largest = 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
    return labels != largest


# ---- styles ----------------------------------------------------------------------------------------------
def maze_grid(rng: np.random.Generator) -> np.ndarray:
    corridor = int(rng.integers(1, 5))
    # corridors span >= 2 planner pixels: a side of <= 32 x corridor cells (pad_to_pixel_grid's 64 / side px)
    frame = int(rng.choice([f for f in (16, 32, 64) if f <= 32 * corridor]))
    pitch = corridor + 1
    m = max(3, (frame - 1) // pitch - int(rng.integers(0, 2)))
    side = m * pitch + 1
    g = np.ones((side, side), bool)
    seen = np.zeros((m, m), bool)
    stack = [(int(rng.integers(m)), int(rng.integers(m)))]
    seen[stack[0]] = True
    _open_cell(g, stack[0], pitch, corridor)
    while stack:
        i, j = stack[-1]
        nbrs = [(i + di, j + dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= i + di < m and 0 <= j + dj < m and not seen[i + di, j + dj]]
        if not nbrs:
            stack.pop()
            continue
        ni, nj = nbrs[int(rng.integers(len(nbrs)))]
        seen[ni, nj] = True
        _open_cell(g, (ni, nj), pitch, corridor)
        _open_between(g, (i, j), (ni, nj), pitch, corridor)
        stack.append((ni, nj))
    for _ in range(int(rng.integers(0, m * m // 8 + 1))):  # loops: real mazes are rarely perfect trees
        i, j = int(rng.integers(m)), int(rng.integers(m))
        di, dj = ((1, 0), (0, 1))[int(rng.integers(2))]
        if i + di < m and j + dj < m:
            _open_between(g, (i, j), (i + di, j + dj), pitch, corridor)
    return g


def _open_cell(g, cell, pitch, width):
    r, c = 1 + cell[0] * pitch, 1 + cell[1] * pitch
    g[r:r + width, c:c + width] = False


def _open_between(g, a, b, pitch, width):
    r0, c0 = 1 + min(a[0], b[0]) * pitch, 1 + min(a[1], b[1]) * pitch
    if a[0] != b[0]:
        g[r0:r0 + pitch + width, c0:c0 + width] = False
    else:
        g[r0:r0 + width, c0:c0 + pitch + width] = False


def rooms_grid(rng: np.random.Generator) -> np.ndarray:
    frame = int(rng.choice([32, 64]))
    pitch = int(rng.integers(4, 11))           # a room is pitch - 1 cells inside
    n = max(3, (frame - 1) // pitch)
    side = n * pitch + 1
    g = np.zeros((side, side), bool)
    g[::pitch, :] = True
    g[:, ::pitch] = True
    door = int(rng.integers(1, 3))
    # a random spanning tree of rooms (every room reachable), then extra doors for loops
    edges = [((i, j), (i + di, j + dj)) for i in range(n) for j in range(n) for di, dj in ((1, 0), (0, 1))
             if i + di < n and j + dj < n]
    order = rng.permutation(len(edges))
    parent = list(range(n * n))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    p_extra = float(rng.uniform(0.2, 0.8))
    for e in order:
        (a, b) = edges[e]
        ra, rb = find(a[0] * n + a[1]), find(b[0] * n + b[1])
        if ra != rb or rng.random() < p_extra:
            parent[ra] = rb
            _door(g, a, b, pitch, door, rng)
    return g


def _door(g, a, b, pitch, width, rng):
    width = min(width, pitch - 1)
    off = int(rng.integers(1, pitch - width + 1))
    if a[0] != b[0]:  # wall row between vertically adjacent rooms
        r, c = (a[0] + 1) * pitch, a[1] * pitch + off
        g[r, c:c + width] = False
    else:
        r, c = a[0] * pitch + off, (a[1] + 1) * pitch
        g[r:r + width, c] = False


def warehouse_grid(rng: np.random.Generator) -> np.ndarray:
    frame = int(rng.choice([32, 64]))
    side_h, side_w = frame, int(rng.integers(frame * 3 // 4, frame + 1))
    g = np.zeros((side_h, side_w), bool)
    margin = int(rng.integers(1, 4))
    depth, aisle = int(rng.integers(1, 3)), int(rng.integers(1, 4))
    shelf_len, cross = int(rng.integers(4, 13)), int(rng.integers(1, 4))
    r = margin
    while r + depth <= side_h - margin:
        c = margin
        while c + 1 <= side_w - margin:
            g[r:r + depth, c:min(c + shelf_len, side_w - margin)] = True
            c += shelf_len + cross
        r += depth + aisle
    pallets = int(rng.integers(0, side_h * side_w // 150 + 1))
    g[rng.integers(0, side_h, pallets), rng.integers(0, side_w, pallets)] = True
    if rng.random() < 0.5:
        g = g.T.copy()
    return g


def cave_grid(rng: np.random.Generator) -> np.ndarray:
    side = int(rng.choice([32, 64]))
    g = rng.random((side, side)) < rng.uniform(0.38, 0.47)
    for _ in range(int(rng.integers(4, 7))):
        walls = ndimage.convolve(g.astype(int), np.ones((3, 3), int), mode="constant", cval=1)
        g = walls >= 5  # the 4-5 rule: a cell is rock when 5 or more of its 3 x 3 block are
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = True
    return g


STYLE_GRIDS = {"maze": maze_grid, "rooms": rooms_grid, "warehouse": warehouse_grid, "cave": cave_grid}


def style_grid(style: str, seed: int) -> np.ndarray:
    """A seeded grid map of ``style`` whose free cells are all connected."""
    if style not in STYLE_GRIDS:
        raise MapStyleError(f"unknown map style {style!r}; choose from {list(MAP_STYLES)}")
    g = STYLE_GRIDS[style](np.random.default_rng([int(seed), MAP_STYLES.index(style), 7]))
    return keep_largest_free_component(g)


def generate_map_style(style: str, seed: int):
    """A seeded scene of ``style``: its grid drawn at a seeded scale, wall colour and floor."""
    grid = style_grid(style, seed)
    rng = np.random.default_rng([int(seed), MAP_STYLES.index(style), 11])
    colors = STYLE_WALL_COLORS[style]
    return grid_to_scene(grid, cell_m=float(rng.uniform(*CELL_M_RANGE)), seed=int(seed),
                         wall_color=colors[int(rng.integers(len(colors)))], floor=FLOORS[int(rng.integers(len(FLOORS)))])
