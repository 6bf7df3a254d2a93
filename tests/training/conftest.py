import numpy as np
import pytest

from planners.masks import trajectory_mask
from training.planner_dataset import PlannerSplit


def synthetic_split(n: int, seed: int = 0, hw=(16, 16)) -> PlannerSplit:
    """Tiny maps: a dark wall row with one door; paths from the top half to the bottom half through the door."""
    rng = np.random.default_rng(seed)
    h, w = hw
    images, starts, goals, trajs, occs, paths = [], [], [], [], [], []
    for _ in range(n):
        img = np.full((h, w, 3), 200, np.uint8)
        occ = np.zeros((h, w), bool)
        door = int(rng.integers(3, w - 3))
        occ[h // 2, :] = True
        occ[h // 2, door - 1:door + 2] = False
        img[occ] = (40, 40, 40)
        s = (int(rng.integers(1, h // 2 - 1)), int(rng.integers(1, w - 1)))
        g = (int(rng.integers(h // 2 + 2, h - 1)), int(rng.integers(1, w - 1)))
        path = np.array([s, (h // 2, door), g], float)
        images.append(img)
        starts.append(s)
        goals.append(g)
        trajs.append(trajectory_mask(hw, path, 1))
        occs.append(occ)
        paths.append(np.rint(path).astype(np.int16))
    off = np.concatenate([[0], np.cumsum([len(p) for p in paths])])
    return PlannerSplit(images=np.stack(images), start=np.array(starts, np.float32), goal=np.array(goals, np.float32),
                        traj=np.stack(trajs), occupancy=np.stack(occs), path_flat=np.concatenate(paths),
                        path_offsets=off, scene_seed=np.zeros(n, np.int64), meta={"synthetic": True})


@pytest.fixture
def tiny_data():
    return synthetic_split(48, 0), synthetic_split(16, 1)
