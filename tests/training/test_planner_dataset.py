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


def test_map_style_samples_follow_the_unchanged_house_samples(tmp_path):
    from bench.planner import dataset_queries
    from training.scenes import scene_kind

    plain = load_split(build_split("topview", "val", 2, seed=5, out=tmp_path / "p", progress=False).parents[1],
                       "topview", "val")
    root = build_split("topview", "val", 4, seed=5, out=tmp_path / "m", progress=False,
                       map_style_fraction=0.5).parents[1]
    mixed = load_split(root, "topview", "val")
    assert np.array_equal(mixed.images[:2], plain.images) and np.array_equal(mixed.start[:2], plain.start)
    assert [scene_kind(s) for s in mixed.scene_seed[2:]] == ["maze", "maze"]  # 8 samples per grid-map scene
    assert mixed.meta["n_map_style_samples"] == 2
    mazes = dataset_queries(str(root), "topview", "val", None, kinds={"maze"})
    assert [q["id"] for q in mazes] == ["val/2", "val/3"] and {q["scene_kind"] for q in mazes} == {"maze"}
    assert len(dataset_queries(str(root), "topview", "val", None, per_kind_limit=1)) == 2
    with pytest.raises(ValueError, match="map-styles"):
        dataset_queries(str(root), "topview", "val", None, kinds={"cave"})
    with pytest.raises(Exception, match="only for the top view"):
        build_split("fpv", "val", 2, out=tmp_path / "f", progress=False, map_style_fraction=0.5)
