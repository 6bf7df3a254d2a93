"""Motion capture: dropouts, latency, noise, determinism, tracked objects."""

import math

import numpy as np
import pytest

from sim.generators import generate_arena
from sim.mocap import MotionCapture
from world.tracking import pose_from_state


def _state(t):
    """13-state of a drone flying +x at 0.5 m/s, yawing at 0.2 rad/s."""
    yaw = 0.2 * t
    return np.array([0.5 * t, 0.0, 1.0, 0.5, 0, 0, math.cos(yaw / 2), 0, 0, math.sin(yaw / 2), 0, 0, 0.2])


def test_dropout_returns_none_and_recovers():
    m = MotionCapture(0, dropouts=[(1.0, 1.5)])
    got = {round(t, 2): m.measure(t, _state(t)) for t in np.arange(0, 2.0, 0.01)}
    assert all(got[t] is None for t in got if 1.0 <= t < 1.5)
    assert all(got[t] is not None for t in got if t < 1.0 or t >= 1.5)


def test_latency_delivers_the_past_pose():
    m = MotionCapture(0, pos_noise_m=0.0, yaw_noise_rad=0.0, latency_s=0.05)
    for t in np.arange(0, 1.0001, 0.01):
        s = m.measure(t, _state(t))
    assert math.isclose(s.t, 0.95, abs_tol=1e-9) and s.t_received == pytest.approx(1.0)
    assert s.position[0] == pytest.approx(0.5 * 0.95, abs=1e-9)
    assert s.yaw == pytest.approx(0.2 * 0.95, abs=1e-6)


def test_noise_statistics_and_determinism():
    m = MotionCapture(3, pos_noise_m=0.01, yaw_noise_rad=0.02, latency_s=0.0)
    xs, yaws = [], []
    for i in range(2000):
        s = m.measure(i * 0.01, np.array([1.0, 2.0, 1.0, 0.3]))
        xs.append(s.position)
        yaws.append(s.yaw)
    xs, yaws = np.array(xs), np.array(yaws)
    assert np.allclose(xs.mean(0), [1, 2, 1], atol=0.002)
    assert np.allclose(xs.std(0), 0.01, rtol=0.1)
    assert np.std(yaws) == pytest.approx(0.02, rel=0.1) and np.mean(yaws) == pytest.approx(0.3, abs=0.002)
    a = MotionCapture(7, latency_s=0.0).measure(0.37, np.array([0, 0, 1, 0.0]))
    b = MotionCapture(7, latency_s=0.0).measure(0.37, np.array([0, 0, 1, 0.0]))
    c = MotionCapture(8, latency_s=0.0).measure(0.37, np.array([0, 0, 1, 0.0]))
    assert a == b and a != c


def test_random_dropouts_follow_the_rate():
    m = MotionCapture(1, dropout_rate=0.1, dropout_duration_s=0.5, horizon_s=2000)
    assert 150 < len(m.dropouts) < 250
    t_in = m.dropouts[5][0] + 0.1
    assert m.measure(t_in, np.array([0, 0, 1, 0.0])) is None


def test_tracked_objects_only_tracked_ones():
    s = generate_arena(0)
    objs = MotionCapture(0).tracked_objects(s, 1.0)
    assert {o.id for o in objs} == {o.id for o in s.objects if o.tracked}
    assert {o.category for o in objs} >= {"blue_box", "black_box", "fire_extinguisher", "drawer"}
    for t in objs:
        o = s.object(t.id)
        assert math.hypot(t.x - o.x, t.y - o.y) < 0.02 and abs(t.z - o.height / 2) < 0.02


def test_bad_input_is_a_typed_error():
    with pytest.raises(ValueError, match="13-state"):
        pose_from_state(np.zeros(5))
    with pytest.raises(ValueError, match="ends before"):
        MotionCapture(0, dropouts=[(2.0, 1.0)])
    m = MotionCapture(0)
    m.measure(1.0, np.array([0, 0, 1, 0.0]))
    with pytest.raises(ValueError, match="backwards"):
        m.measure(0.5, np.array([0, 0, 1, 0.0]))


def test_hashed_normals_are_a_pure_function_of_seed_stream_and_tick():
    from sim.mocap import hashed_normals

    assert hashed_normals(3, 1, 12345) == hashed_normals(3, 1, 12345)
    assert hashed_normals(3, 1, 12345) != hashed_normals(4, 1, 12345) != hashed_normals(3, 2, 12345)
    draws = np.array([hashed_normals(0, 1, t) for t in range(20000)]).ravel()
    assert abs(draws.mean()) < 0.03 and abs(draws.std() - 1.0) < 0.03
    assert np.all(np.isfinite(draws))


def test_slerp_on_floats_is_the_rotation_between_the_two_poses():
    """The delayed pose is interpolated between recorded ones on Python floats; checked against the closed form
    q0 ⊗ (q0⁻¹ ⊗ q1)^a, with the short way round (q1 and -q1 are the same rotation) and nearly equal poses."""
    from sim.mocap import _slerp

    rng = np.random.default_rng(0)
    for k in range(300):
        q0 = rng.normal(size=4)
        q0 /= np.linalg.norm(q0)
        q1 = q0 + (1e-4 if k % 3 == 0 else 1.0) * rng.normal(size=4)
        q1 /= np.linalg.norm(q1)
        a = float(rng.uniform())
        got = np.array(_slerp(tuple(q0), tuple(q1), a))
        if q0 @ q1 < 0:
            q1 = -q1
        # the relative rotation's angle scaled by a, about its own axis
        w, x, y, z = q0
        rel = np.array([w * q1[0] + x * q1[1] + y * q1[2] + z * q1[3],
                        w * q1[1] - x * q1[0] - y * q1[3] + z * q1[2],
                        w * q1[2] + x * q1[3] - y * q1[0] - z * q1[1],
                        w * q1[3] - x * q1[2] + y * q1[1] - z * q1[0]])
        half = math.atan2(np.linalg.norm(rel[1:]), rel[0])
        axis = rel[1:] / max(np.linalg.norm(rel[1:]), 1e-300)
        ra = np.array([math.cos(a * half), *(math.sin(a * half) * axis)])
        want = np.array([w * ra[0] - x * ra[1] - y * ra[2] - z * ra[3],
                         w * ra[1] + x * ra[0] + y * ra[3] - z * ra[2],
                         w * ra[2] - x * ra[3] + y * ra[0] + z * ra[1],
                         w * ra[3] + x * ra[2] - y * ra[1] + z * ra[0]])
        assert np.linalg.norm(got) == pytest.approx(1.0, abs=1e-12)
        assert np.allclose(got, want, atol=1e-7), (k, got, want)
