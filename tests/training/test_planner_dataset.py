"""`dataset build` on the real generators: deterministic from the seed, labels consistent with the occupancy."""

import numpy as np
import pytest

from training.planner_dataset import build_split, load_split


@pytest.mark.parametrize("planner", ["topview", "fpv"])
def test_build_is_deterministic_and_labels_are_free(planner, tmp_path):
    a = load_split(build_split(planner, "val", 3, seed=5, out=tmp_path / "a", progress=False).parents[1], planner, "val")
    b = load_split(build_split(planner, "val", 3, seed=5, out=tmp_path / "b", progress=False).parents[1], planner, "val")
    assert len(a) == 3
    for k in ("images", "start", "goal", "traj", "path_flat"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    h, w = a.shape
    for i in range(3):
        p = a.path(i)
        assert np.abs(p[0] - a.start[i]).max() <= 0.5 and np.abs(p[-1] - a.goal[i]).max() <= 0.5
        assert a.traj[i][np.clip(np.rint(p[:, 0]).astype(int), 0, h - 1), np.clip(np.rint(p[:, 1]).astype(int), 0, w - 1)].all()
        if planner == "topview":  # A* labels never touch the inflated obstacles
            assert not a.occupancy[i][p[:, 0].astype(int), p[:, 1].astype(int)].any()
    if planner == "fpv":
        assert a.depth is not None and a.extras["pose"].shape == (3, 4)
