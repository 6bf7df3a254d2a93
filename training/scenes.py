"""The scenes behind planner dataset scene seeds (both planners, and their benchmarks, draw scenes here).

Mostly multi-room houses; every scene seed ending in 0, 1 or 2 is a flight arena like the one the system flies
in (the paper's top camera sees a 2 x 2 m arena, nothing like a 6 m floor plan; a planner that never saw an
arena in training plans poorly in one).

Scene seeds whose offset within their split's million is >= ``MAP_STYLE_SEED_BASE`` are grid maps of the
styles real benchmark maps have (``sim.map_styles``: maze, rooms, warehouse, cave, in turn): a planner trained on
houses alone plans poorly on one-cell corridors and lattices of rooms. Split ranges start at multiples of a
million (``training.planner_dataset.SPLIT_SCENE_SEED``) and use far fewer than half a million seeds, so the
two ranges never meet.
"""

from __future__ import annotations

import numpy as np

ARENA_SEED_DIGITS = (0, 1, 2)  # scene seeds ending in these are flight arenas (30 % of the scenes)
MAP_STYLE_SEED_BASE = 500_000   # offset within a split's seed range where grid-map scenes start


def scene_kind(scene_seed: int) -> str:
    """'house', 'arena', or a map style ('maze', 'rooms', 'warehouse', 'cave')."""
    from sim.map_styles import MAP_STYLES

    offset = int(scene_seed) % 1_000_000
    if offset >= MAP_STYLE_SEED_BASE:
        return MAP_STYLES[(offset - MAP_STYLE_SEED_BASE) % len(MAP_STYLES)]
    return "arena" if int(scene_seed) % 10 in ARENA_SEED_DIGITS else "house"


def training_scene(scene_seed: int):
    """The scene behind a dataset scene seed."""
    from sim.generators import SceneGenerationError, generate_arena, generate_house
    from world.catalogue import PAPER_TARGETS

    kind_name = scene_kind(scene_seed)
    if kind_name == "house":
        return generate_house(int(scene_seed))
    if kind_name != "arena":
        from sim.map_styles import generate_map_style

        return generate_map_style(kind_name, int(scene_seed))
    rng = np.random.default_rng([int(scene_seed), 31])
    for attempt in range(6):
        objects = [str(o) for o in rng.choice(PAPER_TARGETS, size=int(rng.integers(2, 7)), replace=False)]
        try:
            return generate_arena(int(scene_seed) * 11 + attempt, objects=objects,
                                  n_distractors=int(rng.integers(1, 6)) if attempt < 3 else 0,
                                  min_gap_m=float(rng.uniform(0.3, 0.6)))
        except SceneGenerationError:
            continue
    return generate_arena(int(scene_seed), n_distractors=0)
