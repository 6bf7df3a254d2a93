"""Quadrotor rigid-body model of the paper's Appendix "NMPC Formulation", written once for numpy and CasADi.

State x (13,):  p_W (3) [m], v_W (3) [m/s], q_B = (w, x, y, z) (4) Hamilton, body -> world, ω_B (3) [rad/s].
Input u (4,):   motor thrusts u_1..u_4 [N].

    ṗ = v
    v̇ = R(q) T_B / m + g            T_B = (0, 0, Σ u_i),  g = (0, 0, -9.81)  (the paper's +9.81 is a sign typo)
    q̇ = ½ q ⊗ (0, ω)
    ω̇ = J⁻¹ (τ − ω × J ω)           τ = M u  with the paper's mixing matrix M (Eq. torque_matrix)

The math lives in :func:`dynamics_generic`, which only uses arithmetic operators on scalar components and
builds the result with a namespace's ``stack``; :func:`dynamics` (numpy) and :func:`casadi_dynamics` (CasADi
SX/MX) are the same function handed different namespaces, so controller and simulator cannot drift apart.

Motor layout implied by the mixing matrix (τ = r × F, body x forward, y left, z up):

    motor 1 at (+l_x, -l_y)  front right      yaw torque +k_t u_1
    motor 2 at (+l_x, +l_y)  front left       yaw torque -k_t u_2
    motor 3 at (-l_x, +l_y)  rear left        yaw torque +k_t u_3
    motor 4 at (-l_x, -l_y)  rear right       yaw torque -k_t u_4
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from types import SimpleNamespace
from typing import Any

import numpy as np

GRAVITY = 9.81  # [m/s²], acts along -z in the world frame (ENU)

NX = 13
NU = 4
# Slices of the state vector (use these, never bare numbers).
P = slice(0, 3)
V = slice(3, 6)
Q = slice(6, 10)
W = slice(10, 13)


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of the reference vehicle: a 250 mm (motor-to-motor diagonal) quad with 5" props,
    a 4S battery, an Orange Pi 5B class SBC and an Intel RealSense D435i, as flown in the paper.

    Values are estimates from parts' datasheets and published airframes of the same class, not a measured
    identification; derive variants with :meth:`with_` (the object is frozen so nobody edits a shared set).

    Attributes:
        mass: take-off mass [kg]. ≈ 0.95 kg: frame+motors+ESC+FC 0.42 kg, 4S 1300 mAh 0.16 kg, Orange Pi 5B
            with heatsink 0.07 kg, RealSense D435i 0.072 kg, props/wiring/mocap markers/mounts ≈ 0.23 kg.
        l_x: distance of each motor to the body y axis [m] (250 mm diagonal → 0.125 m arm → 0.125/√2).
        l_y: distance of each motor to the body x axis [m] (square X frame → equal to l_x).
        k_t: yaw torque per unit thrust [m] (= c_Q / c_T of 5" tri-blade props at hover, ≈ 0.016 m;
            RotorPy's Hummingbird uses 0.0136 m for 5" props).
        J: principal moments of inertia (J_x, J_y, J_z) [kg m²]. RotorPy's Hummingbird (0.5 kg, 0.17 m arm)
            has (3.65, 3.68, 7.03)e-3; scaled by mass and a shorter arm with a heavier central stack.
        u_min, u_max: per-motor thrust limits [N]. u_max = 6.5 N (2306 2400 KV on 4S with 5" props gives
            ≈ 9 N static; derated for battery sag and to keep a margin for attitude authority at full
            collective), u_min = 0.2 N (ESC idle, props never reverse). Thrust-to-weight ≈ 2.8.
        arm_radius: radius of the sphere that contains the vehicle incl. props [m] (collision checks).
    """

    mass: float = 0.95
    l_x: float = 0.0884
    l_y: float = 0.0884
    k_t: float = 0.016
    J: tuple[float, float, float] = (4.9e-3, 4.9e-3, 8.8e-3)
    u_min: float = 0.2
    u_max: float = 6.5
    arm_radius: float = 0.18
    gravity: float = field(default=GRAVITY)

    def __post_init__(self) -> None:
        if self.mass <= 0 or min(self.J) <= 0 or self.l_x <= 0 or self.l_y <= 0:
            raise ValueError(f"QuadrotorParams needs positive mass, inertia and arms, got {self!r}")
        if not 0 <= self.u_min < self.hover_thrust < self.u_max:
            raise ValueError(
                f"thrust limits [{self.u_min}, {self.u_max}] N must bracket the hover thrust "
                f"{self.hover_thrust:.3f} N per motor; raise u_max or lower the mass"
            )

    @property
    def hover_thrust(self) -> float:
        """Per-motor thrust that balances gravity, m g / 4 [N] (the paper's u_ref)."""
        return self.mass * self.gravity / 4.0

    @property
    def mixing(self) -> np.ndarray:
        """The paper's mixing matrix M (3, 4): τ_B = M u [N m]."""
        lx, ly, kt = self.l_x, self.l_y, self.k_t
        return np.array([[-ly, ly, ly, -ly], [-lx, -lx, lx, lx], [kt, -kt, kt, -kt]])

    def with_(self, **changes: Any) -> "QuadrotorParams":
        """A copy with some fields changed (e.g. ``params.with_(mass=1.05)`` for a mismatched plant)."""
        return replace(self, **changes)


# ---- the one definition, generic over a namespace ------------------------------------------------------------

def components(x, part: slice) -> list:
    """The scalar components of one state slice (e.g. ``components(x, Q)``) as a list, so the generic math
    below reads the same for a numpy array and a CasADi column."""
    return [x[i] for i in range(part.start, part.stop)]


NUMPY = SimpleNamespace(stack=lambda xs: np.array(xs, dtype=float))


def casadi_namespace():
    import casadi as ca

    return SimpleNamespace(stack=lambda xs: ca.vertcat(*xs))


def quat_multiply_generic(a, b):
    """Hamilton product a ⊗ b of quaternions given as 4 scalar components each; returns a list of 4."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]


def normalized_generic(q) -> tuple[float, float, float, float]:
    """q / |q| for a quaternion given as 4 scalar components (no zero check: callers pass a product or a blend of
    unit quaternions)."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return w / n, x / n, y / n, z / n


def rotate_generic(q, v):
    """R(q) v for a unit quaternion q (4 comps) and vector v (3 comps); returns a list of 3."""
    w, x, y, z = q
    vx, vy, vz = v
    return [
        (1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
        2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
        2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz,
    ]


def dynamics_generic(x, u, params: QuadrotorParams, ns, *, mass=None, inertia=None, a_ext=None,
                     thrust_body=None):
    """ẋ of the Appendix model for any namespace ``ns`` that provides ``stack``.

    Args:
        x: indexable with 13 scalar components (numpy array or CasADi column).
        u: indexable with 4 motor thrusts [N].
        params: vehicle parameters (mixing matrix, and mass/J unless overridden).
        ns: namespace with ``stack(list) -> vector``.
        mass, inertia: override params.mass / params.J (the simulator plant uses this for mismatch).
        a_ext: optional extra world acceleration (3 comps) [m/s²]: drag, wind, disturbance estimate.
        thrust_body: optional override of Σu (e.g. lagged motor forces are passed as u already).
    Returns:
        ẋ as ``ns.stack`` of 13 components.
    """
    m = params.mass if mass is None else mass
    jx, jy, jz = params.J if inertia is None else inertia
    lx, ly, kt = params.l_x, params.l_y, params.k_t
    vx, vy, vz = components(x, V)
    q = components(x, Q)
    wx, wy, wz = components(x, W)
    u1, u2, u3, u4 = u[0], u[1], u[2], u[3]

    thrust = (u1 + u2 + u3 + u4) if thrust_body is None else thrust_body
    acc = rotate_generic(q, [0.0, 0.0, thrust / m])
    acc[2] = acc[2] - params.gravity
    if a_ext is not None:
        acc = [acc[0] + a_ext[0], acc[1] + a_ext[1], acc[2] + a_ext[2]]

    qdot = quat_multiply_generic(q, [0.0, wx, wy, wz])
    qdot = [0.5 * c for c in qdot]

    # τ = M u, the paper's mixing matrix written out row by row.
    tx = ly * (-u1 + u2 + u3 - u4)
    ty = lx * (-u1 - u2 + u3 + u4)
    tz = kt * (u1 - u2 + u3 - u4)
    # ω × Jω
    jwx, jwy, jwz = jx * wx, jy * wy, jz * wz
    cx = wy * jwz - wz * jwy
    cy = wz * jwx - wx * jwz
    cz = wx * jwy - wy * jwx
    wdot = [(tx - cx) / jx, (ty - cy) / jy, (tz - cz) / jz]

    return ns.stack([vx, vy, vz, *acc, *qdot, *wdot])


def dynamics(x: np.ndarray, u: np.ndarray, params: QuadrotorParams, *, a_ext: np.ndarray | None = None) -> np.ndarray:
    """ẋ (13,) of the Appendix model in numpy. x: (13,), u: (4,) [N], a_ext: optional (3,) [m/s²]."""
    return dynamics_generic(np.asarray(x, float), np.asarray(u, float), params, NUMPY, a_ext=a_ext)


def casadi_dynamics(x, u, params: QuadrotorParams, *, a_ext=None):
    """ẋ as a CasADi expression (x: 13×1, u: 4×1 SX/MX), same definition as :func:`dynamics`."""
    return dynamics_generic(x, u, params, casadi_namespace(), a_ext=a_ext)


def casadi_dynamics_function(params: QuadrotorParams):
    """CasADi Function f(x[13], u[4], a_ext[3]) -> ẋ[13]."""
    import casadi as ca

    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    a = ca.SX.sym("a_ext", 3)
    return ca.Function("quad_f", [x, u, a], [casadi_dynamics(x, u, params, a_ext=a)], ["x", "u", "a_ext"], ["xdot"])


def rk4_step(f, x, u, dt: float, *args):
    """One classic Runge-Kutta-4 step of ẋ = f(x, u, *args) with u held (works for numpy and CasADi)."""
    k1 = f(x, u, *args)
    k2 = f(x + 0.5 * dt * k1, u, *args)
    k3 = f(x + 0.5 * dt * k2, u, *args)
    k4 = f(x + dt * k3, u, *args)
    return x + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


# ---- small numpy helpers used by reference, plant and tests -----------------------------------------------------

def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (4,) quaternions (w, x, y, z)."""
    return np.array(quat_multiply_generic(list(a), list(b)), dtype=float)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (= inverse for unit quaternions) of a (4,) quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]], dtype=float)


def quat_from_yaw(psi: float | np.ndarray) -> np.ndarray:
    """quat(0, 0, ψ): rotation by ψ [rad] about world z; (4,) or (..., 4) for an array of yaws."""
    psi = np.asarray(psi, float)
    out = np.zeros(psi.shape + (4,))
    out[..., 0] = np.cos(psi / 2)
    out[..., 3] = np.sin(psi / 2)
    return out


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """R(q) (3, 3), body -> world, for a unit (4,) quaternion."""
    cols = [rotate_generic(list(q), e) for e in ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0])]
    return np.array(cols, dtype=float).T


def yaw_of(q: np.ndarray) -> float:
    """Yaw ψ [rad] of a (4,) quaternion (ZYX convention)."""
    w, x, y, z = q.tolist() if isinstance(q, np.ndarray) else map(float, q)  # floats: math is ~5x numpy here
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def tilt_of(q: np.ndarray) -> float:
    """Tilt [rad] of a (4,) quaternion: the angle between the body z axis and the world's (0 = level)."""
    w, x, y, z = np.asarray(q, float) / max(float(np.linalg.norm(q)), 1e-12)
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))


def hover_state(position=(0.0, 0.0, 1.0), yaw: float = 0.0) -> np.ndarray:
    """State (13,) at rest at ``position`` [m] with heading ``yaw`` [rad]."""
    x = np.zeros(NX)
    x[P] = position
    x[Q] = quat_from_yaw(yaw)
    return x
