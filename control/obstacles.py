"""Smooth obstacle residuals of the Appendix (Eqs. obstacle_distance … obstacle_residual_stack), one definition
for numpy and CasADi.

Each obstacle is a vertical cylinder O_j = (c_x, c_y, r, h) standing on the floor (z = 0 … h). For a position
(x, y, z):

    d     = sqrt((x - c_x)² + (y - c_y)² + ε)
    η     = (1/α) log(1 + exp(α (r_safe - d)))                       softplus penetration of the safe radius
    γ_z   = ½ (1 + tanh(κ z)) · ½ (1 - tanh(κ (z - (h + m_z))))     on between the floor and h + m_z
    h_obs = γ_z η

r_safe = r + ``ObstacleCostConfig.inflation`` (vehicle radius + margin), so the physical cylinder and the
vehicle's own size stay separate in the obstacle list.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# An unused parameter slot is parked here: far outside any arena, zero radius and zero height, so both the
# softplus (d ≫ r_safe) and the vertical activation (h + m_z below any flying height) vanish.
PARKED_OBSTACLE = (1.0e3, 1.0e3, 0.0, -10.0)


@dataclass(frozen=True)
class ObstacleCostConfig:
    """Constants of the obstacle residual.

    Attributes:
        alpha: softplus sharpness α [1/m]; the residual at d = r_safe is log(2)/α.
        inflation: r_safe - r [m]: vehicle radius (props included) plus a clearance margin.
        eps: ε [m²], keeps d differentiable at the cylinder axis.
        kappa: vertical activation sharpness κ [1/m].
        m_z: vertical margin above the cylinder top [m].
    """

    alpha: float = 25.0
    inflation: float = 0.30
    eps: float = 1.0e-4
    kappa: float = 12.0
    m_z: float = 0.25


def _np_ops():
    return np.sqrt, np.log, np.exp, np.tanh


def _ca_ops():
    import casadi as ca

    return ca.sqrt, ca.log, ca.exp, ca.tanh


def vertical_activation_generic(z, h, cfg: ObstacleCostConfig, ops):
    """γ_z of Eq. activation_eq."""
    _, _, _, tanh = ops
    return 0.5 * (1 + tanh(cfg.kappa * z)) * 0.5 * (1 - tanh(cfg.kappa * (z - (h + cfg.m_z))))


def penetration_generic(x, y, cx, cy, r, cfg: ObstacleCostConfig, ops):
    """η of Eq. softplus_eq, with r_safe = r + inflation."""
    sqrt, log, exp, _ = ops
    d = sqrt((x - cx) ** 2 + (y - cy) ** 2 + cfg.eps)
    return log(1 + exp(cfg.alpha * (r + cfg.inflation - d))) / cfg.alpha


def obstacle_residual_generic(p, obstacle, cfg: ObstacleCostConfig, ops):
    """h_obs,j(x) of Eq. final_residual for position p (3 comps) and obstacle (c_x, c_y, r, h)."""
    cx, cy, r, h = obstacle[0], obstacle[1], obstacle[2], obstacle[3]
    return vertical_activation_generic(p[2], h, cfg, ops) * penetration_generic(p[0], p[1], cx, cy, r, cfg, ops)


def obstacle_residuals(p: np.ndarray, obstacles: np.ndarray, cfg: ObstacleCostConfig = ObstacleCostConfig()) -> np.ndarray:
    """h_obs (n_o,) for a position p (3,) and obstacles (n_o, 4) rows (c_x, c_y, r, h), numpy."""
    obstacles = np.asarray(obstacles, float).reshape(-1, 4)
    p = np.asarray(p, float)
    return obstacle_residual_generic(p, obstacles.T, cfg, _np_ops())


def obstacle_residuals_at(xy: np.ndarray, z: float, obstacles: np.ndarray,
                          cfg: ObstacleCostConfig = ObstacleCostConfig()) -> np.ndarray:
    """h_obs of each obstacle (M, 4) at each of N points (N, 2) at height z: (N, M)."""
    xy = np.atleast_2d(np.asarray(xy, float))
    ob = np.asarray(obstacles, float).reshape(-1, 4)
    ops = _np_ops()
    gamma = vertical_activation_generic(float(z), ob[:, 3], cfg, ops)
    eta = penetration_generic(xy[:, None, 0], xy[:, None, 1], ob[None, :, 0], ob[None, :, 1], ob[None, :, 2], cfg, ops)
    return gamma[None, :] * eta


def casadi_obstacle_residuals(p, obstacles, cfg: ObstacleCostConfig = ObstacleCostConfig()):
    """h_obs as a CasADi column (n_o×1) for p (3×1) and an obstacle parameter matrix ``obstacles`` (4×n_o)."""
    import casadi as ca

    n_o = obstacles.shape[1]
    return ca.vertcat(*[obstacle_residual_generic(p, obstacles[:, j], cfg, _ca_ops()) for j in range(n_o)])
