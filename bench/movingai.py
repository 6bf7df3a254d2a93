"""MovingAI benchmark maps (``.map``, the standard ASCII grid format) -> scenes for the top-view planner.

    type octile / height H / width W / map / H rows of W characters
    passable: . G S      blocked: @ O T W (and anything else)

The grid is first max-pooled down to at most ``size_px`` cells per side (a coarse cell is blocked if any fine
cell in it is; walls stay closed), then every blocked run of a row becomes one wall box, in a house-sized
scene (larger side ``side_m``) that the project's top-view renderer draws like the training houses.

It lives in bench/ because its one user is ``bench planner --movingai``: maps nobody here drew, to test the
top-view planner on; nothing trains on them and nothing at run time reads them.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

PASSABLE = set(".GS")


class MovingAIError(ValueError):
    """A file that is not a MovingAI map (the message says which line is wrong)."""


def read_map(path: str | Path) -> np.ndarray:
    """-> (H, W) bool, True = blocked."""
    lines = Path(path).read_text().splitlines()
    header, i = {}, 0
    while i < len(lines) and lines[i].strip().lower() != "map":
        parts = lines[i].split()
        if len(parts) == 2:
            header[parts[0].lower()] = parts[1]
        i += 1
    if i == len(lines) or "height" not in header or "width" not in header:
        raise MovingAIError(f"{path}: expected 'type', 'height H', 'width W' and 'map' header lines")
    h, w = int(header["height"]), int(header["width"])
    rows = lines[i + 1:i + 1 + h]
    if len(rows) != h or any(len(r.rstrip("\n")) < w for r in rows):
        raise MovingAIError(f"{path}: expected {h} rows of {w} characters after 'map'")
    return np.array([[ch not in PASSABLE for ch in r[:w]] for r in rows], bool)


def pool_blocked(blocked: np.ndarray, max_cells: int) -> np.ndarray:
    """Max-pool by the smallest integer factor that brings both sides to <= max_cells."""
    f = max(1, math.ceil(max(blocked.shape) / max_cells))
    if f == 1:
        return blocked
    h, w = math.ceil(blocked.shape[0] / f) * f, math.ceil(blocked.shape[1] / f) * f
    pad = np.ones((h, w), bool)  # padding outside the map counts as blocked
    pad[:blocked.shape[0], :blocked.shape[1]] = blocked
    return pad.reshape(h // f, f, w // f, f).any(axis=(1, 3))


def map_to_scene(blocked: np.ndarray, *, side_m: float = 7.0, seed: int = 0, max_cells: int = 64):
    """A house-kind Scene whose walls are the blocked cells of ``blocked`` (row 0 = +y edge, as images)."""
    from world.scene import Arena, Scene, Wall

    grid = pool_blocked(np.asarray(blocked, bool), max_cells)
    h, w = grid.shape
    cs = side_m / max(h, w)
    W, D = w * cs, h * cs
    walls = []
    for r in range(h):
        y = D / 2 - (r + 0.5) * cs
        c = 0
        while c < w:
            if not grid[r, c]:
                c += 1
                continue
            c0 = c
            while c < w and grid[r, c]:
                c += 1
            xa, xb = -W / 2 + c0 * cs, -W / 2 + c * cs
            # Wall.as_box grows the segment by thickness/2 at each end: pull the ends in so the box is [xa, xb]
            walls.append(Wall(x0=xa + cs / 2, y0=y, x1=xb - cs / 2 + 1e-6, y1=y, thickness=cs, height=2.5))
    return Scene(kind="house", seed=seed, arena=Arena(xmin=-W / 2, xmax=W / 2, ymin=-D / 2, ymax=D / 2, ceiling=2.5),
                 walls=tuple(walls), floor_material="wood", floor_color=(170, 130, 90))
