"""FPV dataset samples: seeded drone poses in generated scenes, each with a visible floor goal 0.6-3 m away and
the clearance-aware A* floor path to it, projected into the FPV image (see ``planners.fpv`` for the masks).

Extras stored with each sample (``training.planner_dataset``): ``pose`` (x, y, z, yaw), ``goal_world`` (3,),
``entry_world`` (3,) and ``world_path_ragged`` (metres, x y: drone, entry point, ..., goal); the benchmark
rebuilds each query's world from them (``bench.judging.fpv_query_world``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planners.config import FPV
from planners.fpv import (
    FPV_HW,
    HIDDEN_GOAL_FRACTION,
    START_PX,
    Z_FLIGHT_M,
    depth_occupancy,
    floor_to_image,
    image_to_floor,
    planner_camera,
)
from planners.masks import trajectory_mask
from world.occupancy import DEFAULT_INFLATE_M

SAMPLES_PER_SCENE = 4
GOAL_RANGE_M = (0.6, 3.0)
GRID_RES_M = 0.05
CLEARANCE_WEIGHT = 1.0
CLEARANCE_SCALE_M = 0.3
POSE_CLEARANCE_M = DEFAULT_INFLATE_M + 0.1  # poses keep this far from obstacles
GOAL_TRIES_PER_POSE = 8


def label_grid(scene):
    """The metric occupancy grid (inflated) the FPV labels are planned on, and the benchmark judges on."""
    from world.occupancy import occupancy_grid

    return occupancy_grid(scene, z_flight=Z_FLIGHT_M, resolution_m=GRID_RES_M, inflate_m=DEFAULT_INFLATE_M)


def label_astar(grid, start_cell, goal_cell) -> np.ndarray | None:
    """The A* the labels use on ``label_grid``'s grid: clearance-aware, so paths keep off walls."""
    from world.astar import astar

    return astar(grid.free, tuple(start_cell), tuple(goal_cell), clearance=grid.clearance_m / GRID_RES_M,
                 clearance_weight=CLEARANCE_WEIGHT, clearance_scale=CLEARANCE_SCALE_M / GRID_RES_M)


def _furniture_under(scene, xy) -> bool:
    return any(o.obstacle and o.contains_xy(np.asarray(xy)[None], 0.15)[0] for o in scene.objects)


@dataclass(frozen=True)
class _Pose:
    xy: np.ndarray  # (2,) drone position on the floor
    yaw: float
    camera: object  # PinholeCamera at the planner's input size
    entry: np.ndarray  # (2,) floor point under START_PX
    entry_cell: np.ndarray

    @property
    def position(self) -> np.ndarray:
        return np.array([self.xy[0], self.xy[1], Z_FLIGHT_M])


def _draw_pose(scene, grid, spots: np.ndarray, rng: np.random.Generator) -> _Pose | None:
    """A seeded drone pose with a free straight lead-in to the image's bottom edge, or None (draw again)."""
    xy = grid.cell_to_world(spots[rng.integers(len(spots))]) + rng.uniform(-0.02, 0.02, 2)
    if _furniture_under(scene, xy):
        return None  # hovering over furniture is not a planning situation (and the FPV sees only it)
    yaw = float(rng.uniform(-math.pi, math.pi))
    cam = planner_camera(np.array([xy[0], xy[1], Z_FLIGHT_M]), yaw)
    entry = image_to_floor(cam, np.array([START_PX], float))[0]
    e_cell = grid.world_to_cell(entry)
    if not (grid.in_bounds(e_cell) and grid.free[e_cell[0], e_cell[1]]):
        return None
    lead = grid.world_to_cell(xy + (entry - xy) * np.linspace(0, 1, 20)[:, None])
    if not (grid.in_bounds(lead).all() and grid.free[lead[:, 0], lead[:, 1]].all()):
        return None  # the straight lead-in from the drone to the image's bottom edge must be free
    return _Pose(xy, yaw, cam, entry, e_cell)


def _visible_goals(pose: _Pose, free_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(indices into ``free_xy``, their pixels): free floor cells 0.6-3 m away that the camera sees."""
    dist = np.hypot(*(free_xy - pose.xy).T)
    cand = np.flatnonzero((dist >= GOAL_RANGE_M[0]) & (dist <= GOAL_RANGE_M[1]))
    if len(cand) == 0:
        return cand, np.zeros((0, 2))
    gpx, inside = floor_to_image(pose.camera, free_xy[cand])
    return cand[inside], gpx[inside]


def _goal_sample(pose: _Pose, grid, rgb, depth, goal_xy, g_px, goal_cell, scene_seed: int) -> dict | None:
    """The sample for one goal, or None when its floor point is hidden or its path leaves the field of view."""
    cam = pose.camera
    gr, gc = int(round(g_px[0])), int(round(g_px[1]))
    expect = cam.world_to_camera(np.array([[*goal_xy, 0.0]]))[0, 2]
    if abs(depth[gr, gc] - expect) > HIDDEN_GOAL_FRACTION * expect:
        return None  # the goal's floor point is hidden behind something
    path = label_astar(grid, pose.entry_cell, goal_cell)
    if path is None:
        return None
    world = grid.cell_to_world(path)
    world[0], world[-1] = pose.entry, goal_xy
    ppx, ok = floor_to_image(cam, world)
    if not ok.all():
        return None  # the path leaves the field of view: not an FPV query
    return {"image": rgb, "depth": depth, "start": START_PX, "goal": (float(g_px[0]), float(g_px[1])),
            "path": np.rint(ppx).astype(int), "traj": trajectory_mask(FPV_HW, ppx, FPV.traj_halfwidth_px),
            "occupancy": depth_occupancy(depth, cam), "scene_seed": scene_seed,
            "extras": {"pose": np.array([*pose.position, pose.yaw], np.float32),
                       "goal_world": np.array([*goal_xy, 0.0], np.float32),
                       "entry_world": np.array([*pose.entry, 0.0], np.float32),
                       "world_path_ragged": np.concatenate([pose.xy[None], world]).astype(np.float32)}}


def build_scene_samples(scene_seed: int, rng: np.random.Generator, n: int, *, randomize: bool = True) -> list[dict]:
    """Up to ``n`` FPV samples (one drone pose each) from one generated scene."""
    from sim.render import DomainRandomization, render_fpv
    from training.scenes import training_scene

    scene = training_scene(scene_seed)
    grid = label_grid(scene)
    spots = np.argwhere(grid.clearance_m >= POSE_CLEARANCE_M)
    free_cells = np.argwhere(grid.free)
    if len(spots) == 0:
        return []
    free_xy = grid.cell_to_world(free_cells)
    dr = DomainRandomization() if randomize else None
    out = []
    for _ in range(n * 6):
        if len(out) == n:
            break
        pose = _draw_pose(scene, grid, spots, rng)
        if pose is None:
            continue
        cand, gpx = _visible_goals(pose, free_xy)
        if len(cand) == 0:
            continue
        rgb, depth = render_fpv(scene, pose.camera, randomization=dr, seed=int(rng.integers(2**31)))
        if np.median(depth) < 0.3:
            continue  # something right in front of the lens
        for _try in range(GOAL_TRIES_PER_POSE):
            j = int(rng.integers(len(cand)))
            sample = _goal_sample(pose, grid, rgb, depth, free_xy[cand[j]], gpx[j], free_cells[cand[j]], scene_seed)
            if sample is not None:
                out.append(sample)
                break
    return out
