"""A*: optimal (equals scipy's Dijkstra), valid 8-connected paths, no corner cutting, clearance cost."""

import math

import numpy as np
import pytest
from scipy.sparse.csgraph import dijkstra

from world import astar as astar_mod
from world.astar import PathQueryError, astar, grid_graph, path_cost
from world.geometry import path_length
from world.occupancy import clearance_px


def _random_map(rng, H=48, W=48):
    free = rng.random((H, W)) > rng.uniform(0.15, 0.4)
    # some walls so that paths must detour
    for _ in range(3):
        r = rng.integers(H)
        free[r, : rng.integers(W // 2, W)] = False
    return free


def _valid(path, free):
    assert free[path[:, 0], path[:, 1]].all()
    step = np.abs(np.diff(path, axis=0))
    assert (step.max(1) == 1).all()
    diag = (step == 1).all(1)
    for (r0, c0), (r1, c1) in zip(path[:-1][diag], path[1:][diag]):
        assert free[r0, c1] and free[r1, c0], "corner cut"


@pytest.mark.parametrize("weight", [0.0, 3.0])
def test_cost_equals_dijkstra_on_random_maps(weight):
    rng = np.random.default_rng(1 + int(weight))
    n_paths = 0
    for _ in range(25):
        free = _random_map(rng)
        cl = clearance_px(~free)
        G = grid_graph(free, clearance=cl, clearance_weight=weight)
        cells = np.argwhere(free)
        s, g = (tuple(cells[i]) for i in rng.choice(len(cells), 2, replace=False))
        dist = dijkstra(G, indices=s[0] * free.shape[1] + s[1])[g[0] * free.shape[1] + g[1]]
        path = astar(free, s, g, clearance=cl, clearance_weight=weight)
        if not np.isfinite(dist):
            assert path is None
            continue
        n_paths += 1
        assert tuple(path[0]) == s and tuple(path[-1]) == g
        _valid(path, free)
        assert math.isclose(path_cost(path, clearance=cl, clearance_weight=weight), dist, rel_tol=1e-9)
        if weight == 0:
            assert math.isclose(path_length(path), dist, rel_tol=1e-9)
    assert n_paths >= 15


def test_python_fallback_matches_compiled_kernel(monkeypatch):
    rng = np.random.default_rng(5)
    free = _random_map(rng, 32, 40)
    cells = np.argwhere(free)
    s, g = (tuple(cells[i]) for i in rng.choice(len(cells), 2, replace=False))
    cl = clearance_px(~free)
    fast = astar(free, s, g, clearance=cl, clearance_weight=1.5)
    monkeypatch.setattr(astar_mod, "_astar_numba", None)
    slow = astar(free, s, g, clearance=cl, clearance_weight=1.5)
    assert (fast is None) == (slow is None)
    if fast is not None:
        assert math.isclose(path_cost(fast, clearance=cl, clearance_weight=1.5),
                            path_cost(slow, clearance=cl, clearance_weight=1.5), rel_tol=1e-12)


def test_no_corner_cutting():
    free = np.ones((3, 3), bool)
    free[0, 1] = free[1, 0] = False  # the diagonal (0,0) -> (1,1) squeezes between two blocked cells
    assert astar(free, (0, 0), (1, 1)) is None
    free[1, 0] = True
    path = astar(free, (0, 0), (1, 1))
    assert path.tolist() == [[0, 0], [1, 0], [1, 1]]


def test_diagonal_moves_and_octile_length():
    free = np.ones((10, 10), bool)
    p = astar(free, (0, 0), (9, 9))
    assert len(p) == 10 and math.isclose(path_length(p), 9 * math.sqrt(2))
    p = astar(free, (0, 0), (3, 9))
    assert math.isclose(path_length(p), 6 + 3 * math.sqrt(2))


def test_clearance_cost_keeps_away_from_obstacles():
    free = np.ones((21, 40), bool)
    free[10, 5:35] = False  # a wall; path from left to right along it
    free[0, :] = free[-1, :] = False
    cl = clearance_px(~free)
    plain = astar(free, (9, 0), (9, 39))
    safe = astar(free, (9, 0), (9, 39), clearance=cl, clearance_weight=5.0, clearance_scale=3.0)
    mean_cl = lambda p: cl[p[:, 0], p[:, 1]].mean()  # noqa: E731
    assert mean_cl(safe) > mean_cl(plain) + 1.0
    assert path_length(safe) > path_length(plain)


def test_unreachable_blocked_and_bad_queries():
    free = np.ones((5, 5), bool)
    free[:, 2] = False
    assert astar(free, (0, 0), (0, 4)) is None
    assert astar(free, (0, 2), (0, 4)) is None  # start not free
    assert astar(free, (1, 1), (1, 1)).tolist() == [[1, 1]]
    with pytest.raises(PathQueryError, match="outside"):
        astar(free, (0, 0), (9, 9))
    with pytest.raises(PathQueryError, match="2-D"):
        astar(np.ones(5, bool), (0, 0), (1, 1))
    with pytest.raises(PathQueryError, match="clearance shape"):
        astar(np.ones((5, 5), bool), (0, 0), (1, 1), clearance=np.ones((4, 4)), clearance_weight=1.0)
    assert path_length(None) == math.inf
