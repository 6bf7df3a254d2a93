import casadi as ca
import numpy as np
import pytest

from control.quadrotor import (
    QuadrotorParams,
    casadi_dynamics_function,
    dynamics,
    hover_state,
    quat_from_yaw,
    quat_to_rotmat,
    rk4_step,
)

PARAMS = QuadrotorParams()


def _random_state(rng):
    x = np.zeros(13)
    x[0:3] = rng.normal(size=3)
    x[3:6] = rng.normal(size=3)
    q = rng.normal(size=4)
    x[6:10] = q / np.linalg.norm(q)
    x[10:13] = rng.normal(size=3)
    return x


def test_hover_equilibrium_keeps_state():
    x = hover_state((0.3, -0.2, 1.1), yaw=0.7)
    u = np.full(4, PARAMS.hover_thrust)
    assert np.allclose(dynamics(x, u, PARAMS), 0.0, atol=1e-12)
    xt = x.copy()
    for _ in range(200):
        xt = rk4_step(lambda a, b: dynamics(a, b, PARAMS), xt, u, 0.01)
    assert np.allclose(xt, x, atol=1e-9)


def test_free_fall_accelerates_down_at_g():
    x = hover_state((0, 0, 2.0), yaw=1.0)
    xdot = dynamics(x, np.zeros(4), PARAMS)
    assert xdot[5] == pytest.approx(-9.81)
    assert np.allclose(xdot[[3, 4]], 0.0)
    # one second of free fall from rest: z = z0 − g/2
    xt = x.copy()
    for _ in range(100):
        xt = rk4_step(lambda a, b: dynamics(a, b, PARAMS), xt, np.zeros(4), 0.01)
    assert xt[2] == pytest.approx(2.0 - 0.5 * 9.81, abs=1e-9)


@pytest.mark.parametrize(
    "u,axis,sign",
    [
        ((0, 1, 1, 0), 0, +1),   # left motors (2, 3) up → roll positive (right side dips)
        ((1, 0, 0, 1), 0, -1),
        ((0, 0, 1, 1), 1, +1),   # rear motors (3, 4) up → pitch positive (nose down)
        ((1, 1, 0, 0), 1, -1),
        ((1, 0, 1, 0), 2, +1),   # motors 1, 3 → +yaw reaction torque, the k_t row
        ((0, 1, 0, 1), 2, -1),
    ],
)
def test_torque_signs_follow_mixing_matrix(u, axis, sign):
    u = np.asarray(u, float)
    x = hover_state()
    wdot = dynamics(x, u, PARAMS)[10:13]
    tau = PARAMS.mixing @ u
    assert np.allclose(wdot, tau / np.asarray(PARAMS.J))
    assert np.sign(wdot[axis]) == sign
    assert np.allclose(np.delete(wdot, axis), 0.0)


def test_mixing_matrix_is_papers():
    lx, ly, kt = PARAMS.l_x, PARAMS.l_y, PARAMS.k_t
    expected = np.array([[-ly, ly, ly, -ly], [-lx, -lx, lx, lx], [kt, -kt, kt, -kt]])
    assert np.array_equal(PARAMS.mixing, expected)


def test_tilted_thrust_accelerates_along_body_z():
    q = np.array([np.cos(0.1), 0.0, np.sin(0.1), 0.0])  # pitch 0.2 rad about y
    x = hover_state()
    x[6:10] = q
    u = np.full(4, 2.0)
    acc = dynamics(x, u, PARAMS)[3:6]
    expected = quat_to_rotmat(q) @ np.array([0, 0, 8.0 / PARAMS.mass]) + np.array([0, 0, -9.81])
    assert np.allclose(acc, expected)
    assert acc[0] > 0  # positive pitch tilts thrust towards +x


def test_rk4_matches_fine_integration():
    rng = np.random.default_rng(3)
    x = _random_state(rng) * np.r_[np.ones(10), 0.3 * np.ones(3)]
    x[6:10] /= np.linalg.norm(x[6:10])
    u = np.array([2.0, 2.6, 2.2, 2.4])
    f = lambda a, b: dynamics(a, b, PARAMS)  # noqa: E731
    coarse = rk4_step(f, x, u, 0.05)
    fine = x.copy()
    for _ in range(1000):
        fine = fine + 5e-5 * f(fine, u)  # explicit Euler, tiny step
    assert np.max(np.abs(coarse - fine)) < 1e-4
    # and RK4 is far better than one Euler step of the same size
    assert np.max(np.abs(x + 0.05 * f(x, u) - fine)) > 10 * np.max(np.abs(coarse - fine))


def test_numpy_and_casadi_dynamics_agree():
    f = casadi_dynamics_function(PARAMS)
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = _random_state(rng)
        u = rng.uniform(PARAMS.u_min, PARAMS.u_max, 4)
        a = rng.normal(size=3)
        num = dynamics(x, u, PARAMS, a_ext=a)
        sym = np.asarray(f(x, u, a)).ravel()
        assert np.allclose(num, sym, atol=1e-12)


def test_params_are_frozen_and_validated():
    with pytest.raises(Exception):
        PARAMS.mass = 2.0  # type: ignore[misc]
    heavier = PARAMS.with_(mass=1.05)
    assert heavier.mass == 1.05 and PARAMS.mass == 0.95
    assert 0.8 <= PARAMS.mass <= 1.1
    assert PARAMS.u_max * 4 > 2 * PARAMS.mass * 9.81  # thrust-to-weight > 2
    with pytest.raises(ValueError, match="bracket the hover thrust"):
        PARAMS.with_(mass=3.0)


def test_quat_from_yaw_is_unit_rotation_about_z():
    q = quat_from_yaw(np.pi / 2)
    R = quat_to_rotmat(q)
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0])
    assert np.isclose(np.linalg.norm(q), 1.0)
    assert ca.__version__  # casadi importable for the symbolic twin
