"""The scenes behind planner dataset scene seeds (both planners, and their benchmarks, draw scenes here).

Mostly multi-room houses; every scene seed ending in 0, 1 or 2 is a flight arena like the one the system flies
in (the paper's top camera sees a 2 x 2 m arena, nothing like a 6 m floor plan; a planner that never saw an
arena in training plans poorly in one).
"""

from __future__ import annotations

import numpy as np

ARENA_SEED_DIGITS = (0, 1, 2)  # scene seeds ending in these are flight arenas (30 % of the scenes)


def scene_kind(scene_seed: int) -> str:
    return "arena" if int(scene_seed) % 10 in ARENA_SEED_DIGITS else "house"


def training_scene(scene_seed: int):
    """The scene behind a dataset scene seed."""
    from sim.generators import SceneGenerationError, generate_arena, generate_house
    from world.catalogue import PAPER_TARGETS

    if scene_kind(scene_seed) == "house":
        return generate_house(int(scene_seed))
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
