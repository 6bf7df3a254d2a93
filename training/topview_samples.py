"""Top-view dataset samples: a generated house or arena, rendered by the top camera at the model's size, its
inflated occupancy on the same pixel grid (``world.occupancy.image_occupancy``), and clearance-aware A* paths
between seeded start/goal pairs in one connected free component.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from planners.config import TOPVIEW
from planners.masks import trajectory_mask
from planners.topview import Z_FLIGHT_M
from world.occupancy import DEFAULT_INFLATE_M

SAMPLES_PER_SCENE = 4
MIN_START_GOAL_PX = 10.0
CLEARANCE_WEIGHT = 1.0  # label paths keep off walls (passed to world.astar.astar)


def sample_start_goal(free: np.ndarray, rng: np.random.Generator, *, min_dist_px: float = MIN_START_GOAL_PX,
                      tries: int = 50) -> tuple[tuple[int, int], tuple[int, int]] | None:
    """Seeded (start, goal) free cells in one 8-connected free component, at least ``min_dist_px`` apart."""
    labels, n = ndimage.label(free, structure=np.ones((3, 3)))
    if n == 0:
        return None
    sizes = np.bincount(labels.ravel())[1:]
    for _ in range(tries):
        comp = 1 + int(rng.choice(n, p=sizes / sizes.sum()))  # by area, so big components dominate
        cells = np.argwhere(labels == comp)
        if len(cells) < 2:
            continue
        a, b = cells[rng.integers(len(cells))], cells[rng.integers(len(cells))]
        if np.hypot(*(a - b)) >= min_dist_px:
            return (int(a[0]), int(a[1])), (int(b[0]), int(b[1]))
    return None


def label_path(free: np.ndarray, clearance: np.ndarray, start, goal) -> np.ndarray | None:
    from world.astar import astar

    return astar(free, start, goal, clearance=clearance, clearance_weight=CLEARANCE_WEIGHT)


def build_scene_samples(scene_seed: int, rng: np.random.Generator, n: int, *, size_px: int = TOPVIEW.image_hw[0],
                        randomize: bool = True) -> list[dict]:
    """Up to ``n`` dataset samples from one generated scene (see training/planner_dataset.py for the keys)."""
    from sim.render import DomainRandomization, render_top
    from training.scenes import training_scene
    from world.camera import top_camera_for
    from world.occupancy import clearance_px, image_occupancy

    scene = training_scene(scene_seed)
    cam = top_camera_for(scene, size_px=size_px)
    dr = DomainRandomization() if randomize else None
    image = render_top(scene, cam, randomization=dr, seed=int(rng.integers(2**31)))
    occ = image_occupancy(scene, cam, z_flight=Z_FLIGHT_M, inflate_m=DEFAULT_INFLATE_M)
    free = ~occ
    clear = clearance_px(occ)
    out = []
    for _ in range(n * 3):
        if len(out) == n:
            break
        sg = sample_start_goal(free, rng)
        if sg is None:
            break
        path = label_path(free, clear, *sg)
        if path is None or len(path) < 2:
            continue
        out.append({"image": image, "start": sg[0], "goal": sg[1], "path": np.asarray(path),
                    "traj": trajectory_mask(occ.shape, path, TOPVIEW.traj_halfwidth_px), "occupancy": occ,
                    "scene_seed": scene_seed})
    return out
