import numpy as np
import pytest

from control.quadrotor import quat_from_yaw, yaw_of
from control.reference import ArcLengthPath, PathError, ProgressTracker, horizon_reference


def test_arc_length_and_interpolation():
    path = ArcLengthPath(np.array([[0, 0, 1], [1, 0, 1], [1, 2, 1]], float))
    assert path.length == pytest.approx(3.0)
    assert np.allclose(path.position(0.5), [0.5, 0, 1])
    assert np.allclose(path.position(2.0), [1, 1, 1])
    assert np.allclose(path.position(10.0), [1, 2, 1])  # clipped at L


def test_horizon_reference_clamps_at_path_end_and_follows_tangent():
    path = ArcLengthPath(np.array([[0, 0, 1], [0, 1, 1]], float))
    ref = horizon_reference(path, s_k=0.6, ds=0.05, n=20, dt=0.05, hover_thrust=2.33)
    assert np.allclose(ref.s, np.minimum(0.6 + 0.05 * np.arange(21), 1.0))
    assert np.allclose(ref.p[-1], [0, 1, 1])
    # yaw along +y, quaternion from yaw
    assert np.allclose(ref.q[0], quat_from_yaw(np.pi / 2))
    assert np.allclose(ref.u, 2.33)
    # v_ref = Δs/dt along the path, zero once clamped
    assert np.allclose(ref.v[0], [0, 1.0, 0])
    assert np.allclose(ref.v[-1], 0.0)


def test_progress_is_monotone_and_windowed_on_self_crossing_path():
    th = np.linspace(0, 2 * np.pi, 400)
    d = 1 + np.sin(th) ** 2
    wp = np.stack([np.cos(th) / d, np.sin(th) * np.cos(th) / d, np.ones_like(th)], 1)
    path = ArcLengthPath(wp)
    tr = ProgressTracker(path, window_ahead=0.5)
    tr.reset(wp[0])
    s_prev = 0.0
    for s_true in np.linspace(0, path.length, 300):
        p = path.position(s_true) + np.array([0.0, 0.0, 0.05])
        s = tr.update(p)
        assert s >= s_prev - 1e-12
        s_prev = s
        # never jumps to the other branch at the crossing
        assert abs(s - s_true) < 0.1
    # moving backwards does not decrease progress
    assert tr.update(wp[0]) == pytest.approx(s_prev)


def test_yaw_fallback_on_vertical_path_and_bad_input():
    path = ArcLengthPath(np.array([[0, 0, 0.5], [0, 0, 1.5]], float))
    ref = horizon_reference(path, 0.0, 0.05, 10, 0.05, 2.0, yaw_fallback=0.4)
    assert yaw_of(ref.q[3]) == pytest.approx(0.4)
    with pytest.raises(PathError, match="shape"):
        ArcLengthPath(np.zeros((3, 2)))
    with pytest.raises(PathError, match="NaN"):
        ArcLengthPath(np.array([[0, 0, np.nan]]))


def test_windowed_projection_matches_dense_search():
    rng = np.random.default_rng(0)
    path = ArcLengthPath(np.cumsum(rng.normal(size=(120, 3)) * 0.1, axis=0))
    for _ in range(40):
        lo = rng.uniform(0, path.length)
        hi = min(path.length, lo + rng.uniform(0.05, 3.0))
        p = path.position(rng.uniform(lo, hi)) + rng.normal(size=3) * 0.1
        s, d = path.project(p, lo, hi)
        ss = np.linspace(lo, hi, 20001)
        dense = np.linalg.norm(path.position(ss) - p, axis=1)
        assert lo - 1e-9 <= s <= hi + 1e-9
        assert d == pytest.approx(dense.min(), abs=1e-3)


def test_projection_over_few_segments_in_python_equals_the_numpy_one(monkeypatch):
    """A window of a few segments is searched in plain Python (cheaper than numpy's per-call overhead at 100 Hz);
    both searches do the same arithmetic, so progress and distance are bit for bit the same."""
    import control.reference as R

    rng = np.random.default_rng(1)
    for trial in range(200):
        m = int(rng.integers(2, 40))
        w = np.cumsum(rng.normal(0, 0.2, (m, 3)), axis=0)
        if trial % 5 == 0 and m > 5:
            w[3:5] = w[2]  # repeated points are dropped
        path = ArcLengthPath(w)
        for _ in range(10):
            p = w[int(rng.integers(0, m))] + rng.normal(0, 0.3, 3)
            lo = float(rng.uniform(-0.5, path.length))
            hi = lo + float(rng.uniform(0.0, 2.0))
            monkeypatch.setattr(R, "_PYTHON_SEGMENTS", 10**9)
            in_python = path.project(p, lo, hi)
            monkeypatch.setattr(R, "_PYTHON_SEGMENTS", -1)
            assert path.project(p, lo, hi) == in_python
