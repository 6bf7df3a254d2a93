"""Top-view diffusion planner: the fixed straight-down camera's RGB -> pixel path -> world waypoints.

Dataset samples (``build_scene_samples``): a generated house or arena, rendered by the top camera at the model's size,
its inflated occupancy on the same pixel grid (``world.occupancy.image_occupancy``), and clearance-aware A* paths
between seeded start/goal pairs in one connected free component. World mapping: the paper's known-height
projection, ``camera.pixel_to_plane(path_px, z=0)`` then lifted to flight altitude.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from planners.config import TOPVIEW
from planners.masks import trajectory_mask
from planners.planner import DiffusionPlanner, PlannerInputError, PlanResult
from world.occupancy import DEFAULT_INFLATE_M

SAMPLES_PER_SCENE = 4
MIN_START_GOAL_PX = 10.0
CLEARANCE_WEIGHT = 1.0  # label paths keep off walls (passed to world.astar.astar)
Z_FLIGHT_M = 1.0
INFLATE_M = DEFAULT_INFLATE_M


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
    """Up to ``n`` dataset samples from one generated scene (see planners/dataset.py for the keys)."""
    from planners.dataset import training_scene
    from sim.render import DomainRandomization, render_top
    from world.camera import top_camera_for
    from world.occupancy import clearance_px, image_occupancy

    scene = training_scene(scene_seed)
    cam = top_camera_for(scene, size_px=size_px)
    dr = DomainRandomization() if randomize else None
    image = render_top(scene, cam, randomization=dr, seed=int(rng.integers(2**31)))
    occ = image_occupancy(scene, cam, z_flight=Z_FLIGHT_M, inflate_m=INFLATE_M)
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


class TopViewPlanner(DiffusionPlanner):
    """``plan(image, start_px, goal_px)`` on the top camera's image; ``to_world`` maps its path to waypoints."""

    def plan_world(self, image, camera, start_xy, goal_xy, *, z_flight: float = Z_FLIGHT_M, **kw
                   ) -> tuple[PlanResult, np.ndarray]:
        """Plan between world (x, y) points seen by ``camera``: -> (result, (K, 3) waypoints, empty if failed)."""
        px, depth = camera.project(np.array([[*start_xy, 0.0], [*goal_xy, 0.0]], float))
        if not camera.in_image(px, depth).all():
            raise PlannerInputError(f"start {start_xy} or goal {goal_xy} is outside the top camera's view")
        res = self.plan(image, px[0], px[1], **kw)
        return res, (self.to_world(res.path_px, camera, z_flight=z_flight) if res.success else np.zeros((0, 3)))

    @staticmethod
    def to_world(path_px: np.ndarray, camera, *, z_flight: float = Z_FLIGHT_M, simplify_px: float = 0.0
                 ) -> np.ndarray:
        """(K, 2) pixel path -> (K', 3) world waypoints at ``z_flight`` through the floor-plane projection."""
        path = np.asarray(path_px, float)
        if simplify_px > 0 and len(path) > 2:
            path = simplify_polyline(path, simplify_px)
        pts = camera.pixel_to_plane(path, 0.0)
        pts[:, 2] = z_flight
        return pts


def simplify_polyline(points: np.ndarray, tol: float) -> np.ndarray:
    """Ramer-Douglas-Peucker: drop points closer than ``tol`` to the chord; keeps both ends."""
    pts = np.asarray(points, float)
    if len(pts) < 3:
        return pts
    a, b = pts[0], pts[-1]
    ab = b - a
    n = np.linalg.norm(ab)
    d = (np.abs(ab[0] * (pts[:, 1] - a[1]) - ab[1] * (pts[:, 0] - a[0])) / n if n > 0
         else np.linalg.norm(pts - a, axis=1))
    i = int(np.argmax(d))
    if d[i] <= tol:
        return np.stack([a, b])
    return np.concatenate([simplify_polyline(pts[:i + 1], tol)[:-1], simplify_polyline(pts[i:], tol)])
