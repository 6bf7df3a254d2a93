import casadi as ca
import numpy as np
import pytest

from control.obstacles import (
    PARKED_OBSTACLE,
    ObstacleCostConfig,
    casadi_obstacle_residuals,
    obstacle_residuals,
)

CFG = ObstacleCostConfig()
CYL = np.array([[0.0, 0.0, 0.2, 1.5]])
R_SAFE = 0.2 + CFG.inflation


def test_residual_near_zero_outside_safe_radius():
    for d in (R_SAFE + 0.3, R_SAFE + 0.5, 2.0):
        h = obstacle_residuals([d, 0.0, 1.0], CYL, CFG)[0]
        assert 0.0 <= h < 1e-3


def test_residual_rises_inside_safe_radius():
    ds = np.linspace(R_SAFE + 0.1, 0.0, 30)
    h = np.array([obstacle_residuals([d, 0.0, 1.0], CYL, CFG)[0] for d in ds])
    assert np.all(np.diff(h) > 0)
    # deep inside, softplus ≈ the penetration depth r_safe − d
    assert h[-1] == pytest.approx(R_SAFE - np.sqrt(CFG.eps), abs=0.01)
    # at the boundary it is log(2)/α
    assert obstacle_residuals([R_SAFE, 0, 1.0], CYL, CFG)[0] == pytest.approx(np.log(2) / CFG.alpha, rel=5e-3)  # ε shifts d slightly


def test_vertical_activation_off_above_cylinder_and_on_below_top():
    inside_xy = [0.1, 0.0]
    h_mid = obstacle_residuals([*inside_xy, 0.8], CYL, CFG)[0]
    h_above = obstacle_residuals([*inside_xy, 1.5 + CFG.m_z + 0.6], CYL, CFG)[0]
    assert h_mid > 0.3
    assert h_above < 1e-3 * h_mid
    # the transition is centred at h + m_z: half activation there
    h_edge = obstacle_residuals([*inside_xy, 1.5 + CFG.m_z], CYL, CFG)[0]
    assert h_edge == pytest.approx(0.5 * h_mid, rel=0.02)


def test_parked_slot_contributes_nothing():
    h = obstacle_residuals([1.0, -1.0, 1.0], np.array([PARKED_OBSTACLE]), CFG)
    assert h[0] < 1e-12


def test_casadi_matches_numpy():
    obs = np.array([[0.0, 0.0, 0.2, 1.5], [1.0, 0.5, 0.1, 2.0], PARKED_OBSTACLE])
    p = ca.SX.sym("p", 3)
    P = ca.SX.sym("O", 4, 3)
    f = ca.Function("h", [p, P], [casadi_obstacle_residuals(p, P, CFG)])
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = rng.uniform([-1, -1, 0], [1.5, 1.5, 2.5])
        assert np.allclose(np.asarray(f(q, obs.T)).ravel(), obstacle_residuals(q, obs, CFG), atol=1e-12)
