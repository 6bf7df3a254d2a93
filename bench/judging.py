"""How the benchmarks decide success: judges that read ground truth the system under test never sees.

Planner paths (``bench planner``):
  top view  ``judge_px``: ends within 2 px of start and goal, no path cell in the inflated obstacles, length <=
            1.5 x the A* label's
  FPV       ``judge_world``: the world path is collision-free on the scene's metric grid (inflated) and ends
            within 0.2 m of the goal; ``fpv_query_world`` rebuilds that world for a dataset sample
Detector queries (``bench detector``): ``grounding_queries`` says which (image, category) pairs are asked.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planners.fpv import DENSIFY_STEP_M, FPVPlanner, planner_camera
from world.camera import PinholeCamera
from world.geometry import densify, path_length

END_TOL_PX = 2.0
MAX_LENGTH_RATIO = 1.5
GOAL_TOL_M = 0.2


@dataclass(frozen=True)
class Verdict:
    """One judged path. ``ratio``: its length over the reference A*'s; ``clear``: its least clearance (px for
    the top view, m for the FPV); both None when there is no path to measure."""

    ok: bool
    why: str  # '' when ok
    ratio: float | None = None
    clear: float | None = None
    end_err_m: float | None = None  # FPV: distance from the path's end to the goal


NO_PATH = Verdict(False, "no path")


# ---- top view --------------------------------------------------------------------------------------------
def judge_px(path, q: dict, astar_len: float, clearance: np.ndarray) -> Verdict:
    """The top view's success test for a pixel path; ``q`` holds the query's start, goal and occupancy."""
    if path is None or len(path) < 2:
        return NO_PATH
    p = np.asarray(path, float)
    h, w = q["occupancy"].shape
    rc = np.rint(p).astype(int)
    if (rc < 0).any() or (rc[:, 0] >= h).any() or (rc[:, 1] >= w).any():
        return Verdict(False, "leaves the image")
    ends = np.hypot(*(p[0] - q["start"])) <= END_TOL_PX and np.hypot(*(p[-1] - q["goal"])) <= END_TOL_PX
    collide = bool(q["occupancy"][rc[:, 0], rc[:, 1]].any())
    ratio = path_length(p) / max(astar_len, 1e-9)
    ok = ends and not collide and ratio <= MAX_LENGTH_RATIO
    why = "" if ok else ("misses an end" if not ends else "collides" if collide else f"too long ({ratio:.2f}x)")
    return Verdict(bool(ok), why, ratio, float(clearance[rc[:, 0], rc[:, 1]].min()))


# ---- FPV -------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FPVWorld:
    """The world behind one FPV dataset sample, for judging: where the drone is, what the goal is, the scene's
    metric occupancy grid and the reference A* length from the drone [m] (NaN when A* finds no path)."""

    camera: PinholeCamera
    grid: object  # world.occupancy.OccupancyGrid
    goal_xy: np.ndarray
    position: np.ndarray
    astar_world_m: float


_GRIDS: dict[int, object] = {}


def scene_grid(scene_seed: int):
    """``training.fpv_samples.label_grid`` of a dataset scene, cached (queries share scenes)."""
    from training.fpv_samples import label_grid
    from training.scenes import training_scene

    if scene_seed not in _GRIDS:
        if len(_GRIDS) > 64:
            _GRIDS.clear()
        _GRIDS[scene_seed] = label_grid(training_scene(int(scene_seed)))
    return _GRIDS[scene_seed]


def fpv_query_world(d, i: int) -> FPVWorld:
    """The world of sample ``i`` of an FPV dataset split ``d`` (``training.planner_dataset.PlannerSplit``)."""
    from training.fpv_samples import label_astar

    pose = d.extras["pose"][i].astype(float)
    grid = scene_grid(int(d.scene_seed[i]))
    goal = d.extras["goal_world"][i][:2].astype(float)
    ref = label_astar(grid, grid.world_to_cell(pose[:2]), grid.world_to_cell(goal))
    ref_len = float("nan") if ref is None else path_length(grid.cell_to_world(ref))
    return FPVWorld(camera=planner_camera(pose[:3], float(pose[3])), grid=grid, goal_xy=goal, position=pose[:3],
                    astar_world_m=ref_len)


def grid_blocked(grid) -> Callable[[np.ndarray], np.ndarray]:
    """``known_blocked`` for ``FPVPlanner.plan_world`` from a metric occupancy grid (inflated): floor points off
    the grid or on an occupied cell."""
    return lambda xy: ~grid.is_free_xy(xy)


def grid_check(grid) -> Callable[[np.ndarray], str]:
    """``known_check`` for ``FPVPlanner.plan_world`` from a metric occupancy grid (inflated): the densified path
    must stay on free cells (``judge_world`` tests the same)."""
    def check(world: np.ndarray) -> str:
        free = grid.is_free_xy(densify(np.asarray(world, float)[:, :2], DENSIFY_STEP_M))
        return "" if free.all() else "collides with a known obstacle"
    return check


def judge_world(path_px, world: FPVWorld) -> Verdict:
    """Success in the world: collision-free on the metric grid (inflated) and ending within 0.2 m of the goal."""
    if path_px is None or len(path_px) < 2:
        return NO_PATH
    wp = FPVPlanner.to_world(path_px, world.camera, position=world.position)[:, :2]
    dense = densify(wp, DENSIFY_STEP_M)
    grid = world.grid
    cells = grid.world_to_cell(dense)
    inb = grid.in_bounds(cells)
    free = np.zeros(len(dense), bool)
    free[inb] = grid.free[cells[inb, 0], cells[inb, 1]]
    clear = np.zeros(len(dense))
    clear[inb] = grid.clearance_m[cells[inb, 0], cells[inb, 1]]
    end_err = float(np.hypot(*(wp[-1] - world.goal_xy)))
    ref = world.astar_world_m
    ratio = path_length(wp) / ref if np.isfinite(ref) and ref > 0 else None
    ok = bool(free.all() and end_err <= GOAL_TOL_M)
    why = "" if ok else ("collides" if not free.all() else f"ends {end_err:.2f} m from the goal")
    return Verdict(ok, why, ratio, float(clear.min()), end_err)


# ---- detector -------------------------------------------------------------------------------------------
def grounding_queries(d: dict, view: str, cats: list[str], min_px: int = 20, min_vis: float = 0.5, *,
                      border_hides: bool = True):
    """The grounding queries of ``build()`` renders ``d`` in ``view``: [(image index, category, [boxes of that
    category in the image])] for each category with an instance >= ``min_vis`` visible and >= ``min_px`` px
    (``bench detector``'s definition; renders built without visibility count every instance as visible).
    ``border_hides=False``: visibility of the part inside the image only, so an object cut by the border to a
    sliver counts as fully visible (the looser rule, reported beside the default)."""
    vis_all = d[f"{view}_vis"]
    if f"{view}_inframe" not in d and (vis_all >= 0).any():
        raise ValueError("these renders' visibility ignores the image border (no in-frame shares): rebuild "
                         "them with training.detector_dataset.build(..., with_visibility=True)")
    if not border_hides:
        inframe = d[f"{view}_inframe"]
        vis_all = np.where(inframe > 0, vis_all / np.maximum(inframe, 1e-9), vis_all)
    out = {}
    for i, box, c, px, vis in zip(d[f"{view}_img"], d[f"{view}_box"], d[f"{view}_cat"], d[f"{view}_px"], vis_all):
        key = (int(i), cats[int(c)])
        out.setdefault(key, {"boxes": [], "eligible": False})
        out[key]["boxes"].append(tuple(map(float, box)))
        if px >= min_px and (vis < 0 or vis >= min_vis):
            out[key]["eligible"] = True
    return [(i, c, v["boxes"]) for (i, c), v in sorted(out.items()) if v["eligible"]]
