"""MovingAI benchmark maps (``.map``, the standard ASCII grid format) -> scenes for the top-view planner.

    type octile / height H / width W / map / H rows of W characters
    passable: . G S      blocked: @ O T W (and anything else)

The grid becomes a scene through ``sim.map_styles.grid_to_scene``, the function the training map styles go
through: max-pooled to at most 64 cells a side (a coarse cell is blocked if any fine cell in it is; walls stay
closed), padded to whole planner pixels per cell, 1.2 m a cell, blocked cells as wall boxes the top-view
renderer draws like the training houses. The file name gives the map style (``map_style_of``), so the benchmark
reports success per style.

It lives in bench/ because its one user is ``bench planner --movingai``: maps nobody here drew, to test the
top-view planner on; nothing trains on them and nothing at run time reads them. ``bench movingai
--write-generated DIR`` writes generated maps of the styles no package ships (labelled ``-gen-`` in the name).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from sim.map_styles import CELL_M, MAP_STYLES, MAX_CELLS, grid_to_scene, style_grid

PASSABLE = set(".GS")
# MovingAI / MAPF-benchmark file-name prefixes -> map style (the benchmark's own families)
STYLE_PREFIXES = (("maze", "maze"), ("room", "rooms"), ("warehouse", "warehouse"), ("cave", "cave"),
                  ("den", "cave"), ("orz", "cave"), ("lak", "cave"), ("ost", "cave"), ("brc", "cave"),
                  ("random", "random"), ("berlin", "street"), ("boston", "street"), ("paris", "street"),
                  ("empty", "empty"))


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


def map_style_of(name: str) -> str:
    """The map style a MovingAI file name says ("maze-32-32-2.map" -> "maze", "room-64-64-8" -> "rooms",
    "Berlin_1_256" -> "street"); "other" for names outside the benchmark's conventions."""
    stem = Path(name).stem.lower()
    for prefix, style in STYLE_PREFIXES:
        if stem.startswith(prefix):
            return style
    return "other"


def write_map(path: str | Path, blocked: np.ndarray) -> Path:
    """Write ``blocked`` ((H, W) bool, True = blocked) as a MovingAI .map file ('@' blocked, '.' free)."""
    blocked = np.asarray(blocked, bool)
    rows = ["".join("@" if b else "." for b in row) for row in blocked]
    path = Path(path)
    path.write_text(f"type octile\nheight {blocked.shape[0]}\nwidth {blocked.shape[1]}\nmap\n" + "\n".join(rows) + "\n")
    return path


def map_to_scene(blocked: np.ndarray, *, cell_m: float = CELL_M, seed: int = 0, max_cells: int = MAX_CELLS):
    """A house-kind Scene whose walls are the blocked cells (``sim.map_styles.grid_to_scene``: pooled to
    ``max_cells``, ``cell_m`` metres a cell, whole planner pixels per cell)."""
    return grid_to_scene(blocked, cell_m=cell_m, seed=seed, max_cells=max_cells)


# ---- `agentic-diffusion bench movingai`: write generated maps of the styles no public package ships ----------
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--write-generated", required=True, metavar="DIR",
                   help="write generated .map files (named <style>-gen-<seed>.map) into DIR")
    p.add_argument("--styles", default="warehouse,cave", help=f"comma-separated subset of {','.join(MAP_STYLES)}")
    p.add_argument("--per-style", type=int, default=2)
    p.add_argument("--seed", type=int, default=900_000, help="first generator seed (training uses seeds below)")


def run(args: argparse.Namespace) -> int:
    styles = [s.strip() for s in args.styles.split(",") if s.strip()]
    bad = [s for s in styles if s not in MAP_STYLES]
    if bad or args.per_style < 1:
        print(f"error: unknown style(s) {bad} or --per-style {args.per_style} < 1; styles: {list(MAP_STYLES)}")
        return 2
    out = Path(args.write_generated)
    out.mkdir(parents=True, exist_ok=True)
    for style in styles:
        for seed in range(args.seed, args.seed + args.per_style):
            print(f"wrote {write_map(out / f'{style}-gen-{seed}.map', style_grid(style, seed))}")
    return 0
