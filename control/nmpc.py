"""NMPC of the Appendix: RK4 multiple shooting, nonlinear least squares, soft obstacle residuals.

    min  Σ_{i<N} ½‖y_i − y_ref,i‖²_W + ½‖y_N − y_ref,N‖²_{W_N}
    s.t. x_{i+1} = f_RK4(x_i, u_i),  u_min ≤ u_i ≤ u_max,  x_min ≤ x_i ≤ x_max,  x_0 = x(t)

    y_i = [p, v, e_q, ω, u, h_obs(x_i)],   y_N = [p, v, e_q, ω, h_obs(x_N)],   W = blkdiag(Q_p, Q_v, Q_q, Q_ω,
    R, w_obs I), W_N the same without R.

Two solvers for the same OCP (``solver=``):
- ``"rti"``: real-time iteration. One Gauss-Newton SQP step per control step: a CasADi function (compiled to C
  once and cached, see :mod:`control.codegen`) evaluates the stage-wise linearisation and GN Hessian
  J̃ᵀJ̃ straight into HPIPM's stage buffers, and HPIPM's Riccati-based interior point solves it, called
  directly with its structures allocated once (:mod:`control.hpipm`; the structure [x0 u0 x1 u1 … xN] with
  dynamics gaps is exactly HPIPM's OCP-QP form). Warm start: the previous solution
  shifted by the control period.
- ``"ipopt"``: the full NLP solved to convergence with IPOPT (exact Hessian), warm-started the same way — the
  baseline the benchmark compares against.

Progress, reference, stall detection and the re-routing escape live in :class:`NMPCController`; see
docs/control.md for the choices.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from control.deadlock import StallMonitor, plan_detour
from control.hpipm import STATUS_TEXT, IpmOptions, OcpQp
from control.obstacles import PARKED_OBSTACLE, ObstacleCostConfig, casadi_obstacle_residuals
from control.quadrotor import (
    NU,
    NX,
    P,
    Q,
    QuadrotorParams,
    V,
    W,
    casadi_dynamics,
    quat_multiply_generic,
    rotate_generic,
    yaw_of,
)
from control.reference import ArcLengthPath, ProgressTracker, horizon_reference_into

log = logging.getLogger(__name__)

NZ = NX + NU          # variables per stage (x_i, u_i)
NP_STAGE = NX + NU     # per-node reference: p(3) v(3) q(4) ω(3) u(4); the state slices, then U_REF
U_REF = slice(NX, NX + NU)  # the reference thrusts inside a node's reference


class NMPCConfig(BaseModel):
    """Everything the NMPC needs besides the vehicle. Frozen; derive with ``model_copy(update=...)``.

    Weights are diagonals of Q_p, Q_v, Q_q, Q_ω, R (W) and the terminal scale (W_N = terminal_scale · W
    without R). Units: weights multiply squared SI residuals (m², (m/s)², –, (rad/s)², N², m²).
    """

    model_config = ConfigDict(frozen=True)

    horizon: int = Field(20, ge=5, description="N, shooting nodes")
    dt: float = Field(0.05, gt=0.0, description="node spacing [s]; N·dt is the prediction horizon")
    control_period: float = Field(0.01, gt=0.0, description="period at which step() is called [s] (100 Hz)")
    speed: float = Field(0.5, gt=0.0, description="reference speed along the path [m/s]; Δs = speed·dt")
    q_p: tuple[float, float, float] = (150.0, 150.0, 250.0)
    q_v: tuple[float, float, float] = (12.0, 12.0, 15.0)
    q_q: tuple[float, float, float] = (20.0, 20.0, 8.0)
    q_w: tuple[float, float, float] = (0.5, 0.5, 0.5)
    r_u: float = Field(0.6, gt=0.0, description="R diagonal [1/N²]")
    w_obs: float = Field(4000.0, ge=0.0, description="obstacle residual weight")
    terminal_scale: float = Field(3.0, gt=0.0, description="W_N = terminal_scale · W (without R)")
    max_obstacles: int = Field(8, ge=1, description="n_o obstacle parameter slots (nearest obstacles fill them)")
    obstacle: ObstacleCostConfig = ObstacleCostConfig()
    # state bounds (the OCP's x_min/x_max), applied to nodes 1..N
    geofence_min: tuple[float, float, float] = (-1.9, -1.9, 0.05)
    geofence_max: tuple[float, float, float] = (1.9, 1.9, 2.6)
    v_max: float = Field(2.5, gt=0.0, description="|v_i| per axis [m/s]")
    w_max: tuple[float, float, float] = (6.0, 6.0, 3.0)
    # solver
    rti_iterations: int = Field(1, ge=1, description="SQP iterations per step (1 = RTI)")
    codegen: bool = Field(True, description="compile the QP-data function to C (cached); False = CasADi VM")
    hessian_reg: float = Field(1e-6, ge=0.0, description="Levenberg term added to the GN Hessian")
    ipopt_max_iter: int = 100
    # offset-free tracking
    disturbance_observer: bool = Field(True, description="estimate a world-frame acceleration bias a_ext")
    dob_time_constant: float = Field(0.4, gt=0.0, description="low-pass time constant of the estimate [s]")
    dob_max: float = Field(3.0, ge=0.0, description="|a_ext| bound per axis [m/s²]")
    # deadlock
    stall_window: float = Field(1.2, gt=0.0, description="progress window [s] for stall detection")
    stall_min_progress: float = Field(0.08, ge=0.0, description="progress [m] below which a window is a stall")
    goal_tolerance: float = Field(0.15, gt=0.0, description="distance to the path end counted as arrived [m]")
    detour_margin: float = Field(0.20, ge=0.0, description="extra radius of a detour around r_safe [m]")
    detour_fence_inset: float = Field(0.05, ge=0.0, description="a detour keeps this far inside the state "
                                      "bounds' x-y box [m] (the onboard node: inside its geofence proper)")
    escape: bool = Field(True, description="re-route around the blocking obstacle when stalled")


@dataclass
class ControlCommand:
    """What one controller step returns.

    u: (4,) motor thrusts [N] to apply now; ok: the solver produced this command; status: why not (or "ok");
    solve_ms: wall time of the step's optimisation [ms]; horizon_x: (N+1, 13) predicted states;
    progress_s, path_length: progress along / length of the active reference path [m] (a re-route replaces
    the path, so compare ``distance_to_goal`` across re-routes); stalled: progress stalled this step;
    distance_to_goal [m] to the end of the path given to ``set_path``; escapes: re-routes so far on this path.
    """

    u: np.ndarray
    ok: bool
    status: str
    solve_ms: float
    horizon_x: np.ndarray
    progress_s: float
    path_length: float
    stalled: bool
    distance_to_goal: float = math.nan
    escapes: int = 0
    solve_cpu_ms: float = math.nan  # CPU time of the step on its thread [ms]: robust to a loaded machine
    reference_ms: float = math.nan  # wall time of progress, stall check, reference and obstacle slots [ms]
    qp_ms: float = math.nan  # wall time of warm start, QP data and the QP solve [ms]


def hover_command(params: QuadrotorParams, x: np.ndarray | None = None) -> np.ndarray:
    """Safe motor thrusts (4,) [N]: hover thrust, plus a PD attitude-levelling torque (keeps the current yaw)
    when a finite state x (13,) is given. Used whenever the optimiser cannot be trusted."""
    u = np.full(4, params.hover_thrust)
    if x is None or not np.all(np.isfinite(x)):
        return u
    q = np.asarray(x[Q], float)
    q = q / max(np.linalg.norm(q), 1e-9)
    psi = yaw_of(q)
    q_level = np.array([math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)])
    qe = np.array(quat_multiply_generic([q_level[0], -q_level[1], -q_level[2], -q_level[3]], list(q)))
    if qe[0] < 0:
        qe = -qe
    # ω ≈ 7 rad/s, ζ ≈ 0.7: levels a 30° tilt in ~0.4 s, well inside the motors' bandwidth (the first gains,
    # 8 and 0.6, took over a second and rang, long enough for a vehicle to slide off while it tilted)
    kp, kd, kv = 50.0, 10.0, 2.0
    jx, jy, jz = params.J
    tau = -np.array([jx, jy, jz]) * (kp * 2.0 * qe[1:] * np.array([1.0, 1.0, 0.0]) + kd * np.asarray(x[W]))
    # thrust tilted back to vertical, T = m (g − k_v v_z) / cos(tilt), limited: hold altitude, don't sink
    tilt_cos = max(1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2), 0.5)
    collective = params.mass * (params.gravity - kv * float(x[5])) / tilt_cos
    mix = np.vstack([np.ones(4), params.mixing])
    u = np.linalg.solve(mix, np.concatenate([[collective], tau]))
    return np.clip(u, params.u_min, params.u_max)


# ---- symbolic OCP pieces ----------------------------------------------------------------------------------------

def _attitude_error(q, q_ref, ca):
    """e_q = vec(q_e), q_e = q_ref⁻¹ ⊗ q: the OCP's attitude residual.

    The paper maps q_e to the hemisphere q_e0 ≥ 0 first (eq. quat_hemisphere). That flips the residual's sign
    and nothing else: its square, the Gauss-Newton Hessian JᵀWJ and gradient JᵀWr are the same either way, so
    the map is left out here and the OCP is the paper's. Smoothing the map instead (tanh(q_e0/σ) for the sign)
    would be wrong: the residual then vanishes at a 180 deg error, a false minimum that pulls turns of 165 deg
    or more to facing exactly away (tests/control/test_nmpc.py)."""
    qr_inv = [q_ref[0], -q_ref[1], -q_ref[2], -q_ref[3]]
    qe = quat_multiply_generic(qr_inv, [q[0], q[1], q[2], q[3]])
    return ca.vertcat(qe[1], qe[2], qe[3])


def attitude_error_numpy(q: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """The paper's hemisphere-mapped attitude residual vec(q̃_e) (3,), for logging and tests; its norm is that of
    the OCP's residual (:func:`_attitude_error`)."""
    qe = quat_multiply_generic([q_ref[0], -q_ref[1], -q_ref[2], -q_ref[3]], list(q))
    return (1.0 if qe[0] >= 0 else -1.0) * np.array(qe[1:])


class OCPFunctions:
    """CasADi functions of one OCP stage, built from control.quadrotor and control.obstacles.

    f_disc(x, u, a_ext) -> x⁺ (RK4 over dt); r_stage(x, u, pref, obs) -> y − y_ref; r_term(x, pref, obs) ->
    y_N − y_ref,N, with pref (17,) = [p v q ω u] reference of the node and obs (4·n_o,) column-major (c_x, c_y,
    r, h) per slot.
    """

    def __init__(self, params: QuadrotorParams, cfg: NMPCConfig) -> None:
        import casadi as ca

        self.ca = ca
        n_o = cfg.max_obstacles
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", NU)
        a = ca.SX.sym("a_ext", 3)
        pref = ca.SX.sym("pref", NP_STAGE)
        obs = ca.SX.sym("obs", 4 * n_o)
        obs_m = ca.reshape(obs, 4, n_o)
        self.n_o = n_o
        self.n_r = 16 + n_o
        self.n_rN = 12 + n_o

        f = lambda xx, uu, aa: casadi_dynamics(xx, uu, params, a_ext=aa)  # noqa: E731
        h = cfg.dt
        k1 = f(x, u, a)
        k2 = f(x + 0.5 * h * k1, u, a)
        k3 = f(x + 0.5 * h * k2, u, a)
        k4 = f(x + h * k3, u, a)
        x_next = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        self.f_disc = ca.Function("f_disc", [x, u, a], [x_next])

        h_obs = casadi_obstacle_residuals(x[P], obs_m, cfg.obstacle)
        e_q = _attitude_error(x[Q], pref[Q], ca)
        common = [x[P] - pref[P], x[V] - pref[V], e_q, x[W] - pref[W]]
        r_stage = ca.vertcat(*common, u - pref[U_REF], h_obs)
        r_term = ca.vertcat(*common, h_obs)
        self.r_stage = ca.Function("r_stage", [x, u, pref, obs], [r_stage])
        self.r_term = ca.Function("r_term", [x, pref, obs], [r_term])

        # Gauss-Newton pieces of one stage, z = (x, u)
        w_st = ca.SX.sym("w_st", self.n_r)
        w_tm = ca.SX.sym("w_tm", self.n_rN)
        z = ca.vertcat(x, u)
        jr = ca.jacobian(r_stage, z)
        wr = w_st * r_stage
        H = ca.mtimes(jr.T, ca.diag(w_st)) @ jr + cfg.hessian_reg * ca.SX.eye(NZ)
        g = ca.mtimes(jr.T, wr)
        A = ca.jacobian(x_next, x)
        B = ca.jacobian(x_next, u)
        self.stage_lin = ca.Function(
            "stage_lin", [x, u, pref, obs, a, w_st], [x_next, A, B, H, g, 0.5 * ca.dot(r_stage, wr)],
            ["x", "u", "pref", "obs", "a", "w"], ["xn", "A", "B", "H", "g", "cost"])
        jN = ca.jacobian(r_term, x)
        wrN = w_tm * r_term
        HN = ca.mtimes(jN.T, ca.diag(w_tm)) @ jN + cfg.hessian_reg * ca.SX.eye(NX)
        self.term_lin = ca.Function(
            "term_lin", [x, pref, obs, w_tm], [HN, ca.mtimes(jN.T, wrN), 0.5 * ca.dot(r_term, wrN)],
            ["x", "pref", "obs", "w"], ["H", "g", "cost"])


def build_qp_data_function(params: QuadrotorParams, cfg: NMPCConfig, fns: OCPFunctions):
    """MX function qp_data(w̄, Pref, obs, a_ext, w_st, w_tm) -> (H, g, A, b, cost, dx_free) of the GN-QP in Δw
    with w = [x0 u0 … x_{N-1} u_{N-1} x_N]: ½ΔwᵀHΔw + gᵀΔw, A Δw = b (dynamics gaps, HPIPM layout).
    dx_free ((N+1)·NX): the states' steps of the QP's free response, Δx_0 = 0 and every Δu = 0 — the one point
    that satisfies A Δw = b whatever the bounds, which the RTI uses to keep its QP feasible."""
    ca = fns.ca
    N = cfg.horizon
    nw = N * NZ + NX
    wbar = ca.MX.sym("w", nw)
    Pref = ca.MX.sym("Pref", NP_STAGE, N + 1)
    obs = ca.MX.sym("obs", 4 * fns.n_o)
    a = ca.MX.sym("a_ext", 3)
    w_st = ca.MX.sym("w_st", fns.n_r)
    w_tm = ca.MX.sym("w_tm", fns.n_rN)

    Z = ca.reshape(wbar[: N * NZ], NZ, N)
    X = Z[:NX, :]
    U = Z[NX:, :]
    xN = wbar[N * NZ:]
    mapped = fns.stage_lin.map(N)
    xn, Aall, Ball, Hall, gall, cost = mapped(X, U, Pref[:, :N], obs, a, w_st)
    HN, gN, costN = fns.term_lin(xN, Pref[:, N], obs, w_tm)

    H = ca.diagcat(*ca.horzsplit(Hall, NZ), HN)
    g = ca.vertcat(ca.vec(gall), gN)
    A_blocks = ca.horzsplit(Aall, NX)
    B_blocks = ca.horzsplit(Ball, NU)
    rows = []
    minus_i = -ca.MX.eye(NX)
    for k in range(N):
        row = []
        if k > 0:
            row.append(ca.MX(NX, k * NZ))
        row += [A_blocks[k], B_blocks[k], minus_i]
        rest = nw - (k + 1) * NZ - NX
        if rest > 0:
            row.append(ca.MX(NX, rest))
        rows.append(ca.horzcat(*row))
    A = ca.vertcat(*rows)
    X_next = ca.horzcat(X[:, 1:], xN)
    gaps = X_next - xn
    b = ca.vec(gaps)                    # A Δw = −(f(x̄_k, ū_k) − x̄_{k+1})
    free = [ca.MX(NX, 1)]               # Δx_{k+1} = A_k Δx_k − b_k from Δx_0 = 0
    for k in range(N):
        free.append(ca.mtimes(A_blocks[k], free[-1]) - gaps[:, k])
    return ca.Function("qp_data", [wbar, Pref, obs, a, w_st, w_tm],
                       [H, g, A, b, ca.sum2(cost) + costN, ca.vertcat(*free)],
                       ["w", "Pref", "obs", "a", "w_st", "w_tm"], ["H", "g", "A", "b", "cost", "dx_free"])


def residual_weights(cfg: NMPCConfig) -> tuple[np.ndarray, np.ndarray]:
    """The diagonals of W (stage, 16 + n_o) and W_N (terminal, 12 + n_o)."""
    n_o, ts = cfg.max_obstacles, cfg.terminal_scale
    w_st = np.concatenate([cfg.q_p, cfg.q_v, cfg.q_q, cfg.q_w, np.full(NU, cfg.r_u), np.full(n_o, cfg.w_obs)])
    w_tm = np.concatenate([ts * np.asarray(cfg.q_p), ts * np.asarray(cfg.q_v), ts * np.asarray(cfg.q_q),
                           ts * np.asarray(cfg.q_w), np.full(n_o, cfg.w_obs)])
    return w_st, w_tm


def build_rti_qp_function(cfg: NMPCConfig, fns: OCPFunctions, qp_data, lbw: np.ndarray, ubw: np.ndarray):
    """The per-step QP of the RTI as one function of one packed vector (see :class:`RTIPacking`), in HPIPM's
    stage blocks (:class:`control.hpipm.OcpQp`, every output dense and column-major):

        rti_qp(z) -> (A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu),   z = [w̄, vec(Pref), obs, a_ext]

    so a step writes one numpy vector and reads the solver's buffers back; no conversion or bound arithmetic
    runs in Python. The bounds are relative to w̄, and zero on x_0 (Δx_0 = 0 imposes x_0 = x(t); the vehicle is
    where it is).

    The bounds are loosened so that the QP is feasible by construction: to include 0 where w̄ already violates
    them, and to include the free response (every Δu = 0) where the linearised dynamics from the measured x_0
    break them. The first nodes' positions are all but fixed by x_0 (an input reaches a position through two
    integrations), so a vehicle standing on the floor with a noisy downward velocity estimate, below the fence's
    0.05 m floor, made the QP infeasible at every step: the solver failed for as long as the vehicle stayed there
    and the fallback thrusts tipped it over. A bound loosened this way still pushes every later node inside.
    Weights and bounds are constants of the function: they are fixed per controller."""
    ca = fns.ca
    N = cfg.horizon
    pk = RTIPacking(N, fns.n_o)
    z = ca.MX.sym("z", pk.size)
    w = z[pk.w]
    Pref = ca.reshape(z[pk.pref], NP_STAGE, N + 1)
    w_st, w_tm = residual_weights(cfg)
    H, g, A, b, _cost, dx_free = qp_data(w, Pref, z[pk.obs], z[pk.a_ext], w_st, w_tm)
    # the free response laid out like Δw: node states from dx_free, inputs 0
    dw_free = ca.vertcat(*[ca.vertcat(dx_free[k * NX:(k + 1) * NX], ca.MX(NU, 1)) for k in range(N)],
                         dx_free[N * NX:])
    movable = np.ones(pk.nw)
    movable[:NX] = 0.0
    dlb = ca.fmin(ca.fmin(lbw - w, 0.0), dw_free) * movable
    dub = ca.fmax(ca.fmax(ubw - w, 0.0), dw_free) * movable

    # HPIPM's stage blocks out of the sparse H (block diagonal over z_k = [x_k; u_k]) and A = [… A_k B_k −I …]
    def stage(k):
        return slice(k * NZ, (k + 1) * NZ)

    Hk = [H[stage(k), stage(k)] for k in range(N)]
    Ak = [A[k * NX:(k + 1) * NX, k * NZ: k * NZ + NX] for k in range(N)]
    Bk = [A[k * NX:(k + 1) * NX, k * NZ + NX:(k + 1) * NZ] for k in range(N)]
    gk = [g[stage(k)] for k in range(N)]

    def blocks(mats):
        return ca.densify(ca.horzcat(*mats))

    def node_bounds(d):  # (x part of every node, u part of every stage)
        return (blocks([d[k * NZ: k * NZ + NX] for k in range(N)] + [d[N * NZ:]]),
                blocks([d[k * NZ + NX:(k + 1) * NZ] for k in range(N)]))

    (lbx, lbu), (ubx, ubu) = node_bounds(dlb), node_bounds(dub)
    outs = [blocks(Ak), blocks(Bk), ca.densify(ca.reshape(-b, NX, N)),  # Δx_{k+1} = A_k Δx_k + B_k Δu_k − b_k
            blocks([h[:NX, :NX] for h in Hk] + [H[N * NZ:, N * NZ:]]), blocks([h[NX:, :NX] for h in Hk]),
            blocks([h[NX:, NX:] for h in Hk]), blocks([v[:NX] for v in gk] + [g[N * NZ:]]),
            blocks([v[NX:] for v in gk]), lbx, ubx, lbu, ubu]
    return ca.Function("rti_qp", [z], outs, ["z"], RTI_QP_OUTPUTS)


RTI_QP_OUTPUTS = ["A", "B", "b", "Q", "S", "R", "q", "r", "lbx", "ubx", "lbu", "ubu"]  # = OcpQp's buffers


@dataclass(frozen=True)
class RTIPacking:
    """Where each per-step parameter lives in the packed input of :func:`build_rti_qp_function`: the linearisation
    point w̄ (nw), the node references column-major (17 · (N+1)), the obstacle slots (4 · n_o), a_ext (3)."""

    horizon: int
    n_obstacles: int

    @property
    def nw(self) -> int:
        return self.horizon * NZ + NX

    @property
    def w(self) -> slice:
        return slice(0, self.nw)

    @property
    def pref(self) -> slice:
        return slice(self.nw, self.nw + NP_STAGE * (self.horizon + 1))

    @property
    def obs(self) -> slice:
        return slice(self.pref.stop, self.pref.stop + 4 * self.n_obstacles)

    @property
    def a_ext(self) -> slice:
        return slice(self.obs.stop, self.obs.stop + 3)

    @property
    def size(self) -> int:
        return self.a_ext.stop


class _CopyingCall:
    """The RTI's QP function through the CasADi virtual machine (no C compiler): the same ``run()`` as the
    compiled :class:`control.codegen.DirectCall`, copying each output into its buffer (slower, same numbers)."""

    def __init__(self, fn, outputs: list[np.ndarray], z: np.ndarray) -> None:
        self._fn, self._outputs, self._z = fn, outputs, z

    def run(self) -> None:
        import casadi as ca

        for buf, value in zip(self._outputs, self._fn.call([ca.DM(self._z)])):
            buf.reshape(-1)[:] = value.full().reshape(-1, order="F")


# ---- the controller -------------------------------------------------------------------------------------------

class NMPCController:
    """Receding-horizon path follower with obstacle residuals.

    Usage::

        ctrl = NMPCController(params, NMPCConfig(speed=0.5))
        ctrl.set_obstacles([(1.0, 0.0, 0.2, 1.5)])
        ctrl.set_path(waypoints)              # (M, 3) world [m]
        cmd = ctrl.step(t, x)                 # x (13,) measured state → cmd.u (4,) [N]

    ``step`` never raises: a failed solve returns a safe command (the previous plan's next input if that
    plan is still fresh, else :func:`hover_command`) with ``ok=False`` and the reason in ``status``.
    """

    def __init__(self, params: QuadrotorParams, config: NMPCConfig | None = None, *, solver: str = "rti") -> None:
        if solver not in ("rti", "ipopt"):
            raise ValueError(f"unknown solver {solver!r}; use 'rti' (real time) or 'ipopt' (baseline)")
        self.params = params
        self.cfg = config or NMPCConfig()
        self.solver_name = solver
        N = self.cfg.horizon
        self.N = N
        self.nw = N * NZ + NX
        self._fns = OCPFunctions(params, self.cfg)
        self._build_bounds()
        # the per-step parameters, written in place into one packed vector (see RTIPacking)
        self._pack = RTIPacking(N, self.cfg.max_obstacles)
        self._z = np.zeros(self._pack.size)
        self._z_pref = self._z[self._pack.pref].reshape(N + 1, NP_STAGE)  # row i = node i (column-major Pref)
        self._z_pref[:, U_REF] = params.hover_thrust
        self._z_obs = self._z[self._pack.obs].reshape(self.cfg.max_obstacles, 4)
        self._z_a_ext = self._z[self._pack.a_ext]
        self._node_index = np.arange(N + 1, dtype=float)
        self._prev_nodes, self._next_nodes = np.empty((N + 1, NZ)), np.empty((N + 1, NZ))  # _warm_start's
        if solver == "rti":
            self._build_rti()
        else:
            self._build_ipopt()
        self._obstacles = np.zeros((0, 4))
        self.a_ext = np.zeros(3)
        self._w_st, self._w_tm = residual_weights(self.cfg)
        self._goal_path: ArcLengthPath | None = None
        self._path: ArcLengthPath | None = None
        self._tracker: ProgressTracker | None = None
        self._stall = StallMonitor(self.cfg.stall_window, self.cfg.stall_min_progress)
        self.escapes = 0
        self.stall_events = 0
        self.last_replan_ms = 0.0
        self._w: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._last_t: float | None = None
        self._last_ok_t: float | None = None
        self._prev_meas: tuple[float, np.ndarray, np.ndarray] | None = None  # (t, x, u applied)

    # ---- setup ---------------------------------------------------------------------------------------------------
    def _build_bounds(self) -> None:
        cfg, p = self.cfg, self.params
        x_lo = np.full(NX, -np.inf)
        x_hi = np.full(NX, np.inf)
        x_lo[P], x_hi[P] = cfg.geofence_min, cfg.geofence_max
        x_lo[V], x_hi[V] = -cfg.v_max, cfg.v_max
        x_lo[Q], x_hi[Q] = -1.5, 1.5
        x_lo[W], x_hi[W] = -np.asarray(cfg.w_max), cfg.w_max
        u_lo, u_hi = np.full(NU, p.u_min), np.full(NU, p.u_max)
        lb = np.concatenate([np.tile(np.concatenate([x_lo, u_lo]), self.N), x_lo])
        ub = np.concatenate([np.tile(np.concatenate([x_hi, u_hi]), self.N), x_hi])
        self._lbw, self._ubw = lb, ub

    def _build_rti(self) -> None:
        from control.codegen import direct_call

        fn = build_rti_qp_function(self.cfg, self._fns, build_qp_data_function(self.params, self.cfg, self._fns),
                                   self._lbw, self._ubw)
        # IpmOptions' defaults are the NMPC's: speed mode, a cold start each step (the RTI's QP changes every
        # step), converged to 1e-7
        self._qp = OcpQp(self.N, NX, NU, IpmOptions())
        self._qp_buffers = [getattr(self._qp, name) for name in RTI_QP_OUTPUTS]
        self._rti_qp = direct_call(fn) if self.cfg.codegen else None
        if self._rti_qp is not None:  # compiled: evaluates straight into HPIPM's stage buffers
            self._rti_qp.bind(self._qp_buffers, [self._z])
        else:
            self._rti_qp = _CopyingCall(fn, self._qp_buffers, self._z)
        self._dw = np.empty(self.nw)
        self._dw_x = self._dw[: self.N * NZ].reshape(self.N, NZ)[:, :NX]
        self._dw_u = self._dw[: self.N * NZ].reshape(self.N, NZ)[:, NX:]

    def _build_ipopt(self) -> None:
        import casadi as ca

        N, fns = self.N, self._fns
        w = ca.SX.sym("w", self.nw)
        Pref = ca.SX.sym("Pref", NP_STAGE, N + 1)
        obs = ca.SX.sym("obs", 4 * fns.n_o)
        a = ca.SX.sym("a", 3)
        w_st = ca.SX.sym("w_st", fns.n_r)
        w_tm = ca.SX.sym("w_tm", fns.n_rN)
        J = 0
        gaps = []
        for k in range(N):
            xk = w[k * NZ: k * NZ + NX]
            uk = w[k * NZ + NX: (k + 1) * NZ]
            xk1 = w[(k + 1) * NZ: (k + 1) * NZ + NX]
            r = fns.r_stage(xk, uk, Pref[:, k], obs)
            J += 0.5 * ca.dot(r, w_st * r)
            gaps.append(fns.f_disc(xk, uk, a) - xk1)
        xN = w[N * NZ:]
        rN = fns.r_term(xN, Pref[:, N], obs)
        J += 0.5 * ca.dot(rN, w_tm * rN)
        p = ca.vertcat(ca.vec(Pref), obs, a, w_st, w_tm)
        nlp = {"x": w, "p": p, "f": J, "g": ca.vertcat(*gaps)}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.max_iter": self.cfg.ipopt_max_iter, "ipopt.tol": 1e-6,
                "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-3, "error_on_fail": False}
        self._nlp = ca.nlpsol("nmpc_ipopt", "ipopt", nlp, opts)

    @property
    def lookahead(self) -> float:
        """[m] the path length one horizon covers at the reference speed (N · dt · speed)."""
        return float(self.cfg.speed * self.cfg.dt * self.cfg.horizon)

    def set_obstacles(self, cylinders: list[tuple[float, float, float, float]]) -> None:
        """Vertical cylinders (c_x, c_y, r, h) [m] standing on the floor; more than ``max_obstacles`` is fine
        (the nearest fill the parameter slots each step)."""
        arr = np.asarray(cylinders if len(cylinders) else np.zeros((0, 4)), float).reshape(-1, 4)
        if not np.all(np.isfinite(arr)) or np.any(arr[:, 2:] < 0):
            raise ValueError("cylinders must be finite rows (c_x, c_y, r >= 0, h >= 0) in metres")
        self._obstacles = arr

    def set_path(self, waypoints: np.ndarray) -> None:
        """Follow the path through waypoints (M, 3) [m] (world). Raises PathError for a malformed array."""
        path = ArcLengthPath(waypoints)
        self._goal_path = path
        self._activate_path(path)
        self.escapes = 0
        self.stall_events = 0

    def _activate_path(self, path: ArcLengthPath, p_now: np.ndarray | None = None) -> None:
        self._path = path
        self._tracker = ProgressTracker(path, window_ahead=max(1.0, 3 * self.cfg.speed * self.cfg.dt * self.N))
        self._tracker_needs_reset = True
        if p_now is not None:
            self._tracker.reset(p_now)
            self._tracker_needs_reset = False
        self._stall.reset()

    @property
    def path(self) -> ArcLengthPath | None:
        """The active reference path (the set path, or its re-routed version after an escape)."""
        return self._path

    # ---- one step ------------------------------------------------------------------------------------------------
    def step(self, t: float, x: np.ndarray) -> ControlCommand:
        """Compute motor thrusts for measured state x (13,) at time t [s]. Never raises."""
        t0 = time.perf_counter()
        self._cpu0 = time.thread_time()  # a CPU clock read is a system call (~10 µs here): one pair per step
        self._stage_s = [0.0, 0.0]  # reference, QP data + QP [s, wall clock]
        try:
            cmd = self._step(t, np.asarray(x, float).reshape(-1), t0)
        except Exception as exc:  # the loop must keep flying: report, don't raise
            log.exception("NMPC step failed")
            cmd = self._fallback(x, f"exception: {type(exc).__name__}: {exc}", t0)
        cmd.solve_cpu_ms = (time.thread_time() - self._cpu0) * 1e3
        cmd.reference_ms, cmd.qp_ms = self._stage_s[0] * 1e3, self._stage_s[1] * 1e3
        return cmd

    def _fallback(self, x, why: str, t0: float) -> ControlCommand:
        self._prev_meas = None  # the disturbance observer must not see an input it did not predict
        x = np.asarray(x, float).reshape(-1) if np.size(x) == NX else None
        u = None
        # the previous plan's next input, if that plan is finite and younger than one node
        if (self._w is not None and self._last_ok_t is not None and self._last_t is not None
                and self._last_t - self._last_ok_t < self.cfg.dt and np.all(np.isfinite(self._w))):
            u_prev = self._w[NX:NZ]
            u = np.clip(u_prev, self.params.u_min, self.params.u_max)
        if u is None:
            u = hover_command(self.params, x)
        hx = np.full((self.N + 1, NX), np.nan) if self._w is None else self._horizon_x()
        return ControlCommand(u=u, ok=False, status=why, solve_ms=(time.perf_counter() - t0) * 1e3,
                              horizon_x=hx, progress_s=self._tracker.s if self._tracker else 0.0,
                              path_length=self._path.length if self._path else 0.0, stalled=False,
                              escapes=self.escapes)

    def _horizon_x(self) -> np.ndarray:
        w = self._w
        X = np.empty((self.N + 1, NX))
        X[: self.N] = w[: self.N * NZ].reshape(self.N, NZ)[:, :NX]
        X[self.N] = w[self.N * NZ:]
        return X

    def _select_obstacles(self, p: np.ndarray) -> None:
        """Fill the obstacle slots of the packed parameters: the nearest cylinders, parked slots after them."""
        slots = self._z_obs
        slots[:] = PARKED_OBSTACLE
        if len(self._obstacles):
            # nearest by horizontal surface distance; height is left to the vertical activation
            clear = np.hypot(p[0] - self._obstacles[:, 0], p[1] - self._obstacles[:, 1]) - self._obstacles[:, 2]
            order = np.argsort(clear)[: len(slots)]
            slots[: len(order)] = self._obstacles[order]

    def _step(self, t: float, x: np.ndarray, t0: float) -> ControlCommand:
        if x.shape != (NX,) or not np.isfinite(x).all():
            self._last_t = t
            return self._fallback(x, f"invalid state: need 13 finite values, got shape {x.shape}"
                                     f"{' with NaN/inf' if x.shape == (NX,) else ''}", t0)
        if self._path is None:
            # no path: hold the current position
            self._goal_path = ArcLengthPath(x[None, P])
            self._activate_path(self._goal_path)
        q_norm = math.sqrt(float(x[Q] @ x[Q]))
        if not 0.5 < q_norm < 1.5:
            self._last_t = t
            return self._fallback(x, f"invalid state: quaternion norm {q_norm:.3g}, expected ≈ 1", t0)
        x = x.copy()
        x[Q] /= q_norm
        cfg, N = self.cfg, self.N
        p = x[P]
        t_ref = time.perf_counter()

        # progress and stall handling
        if self._tracker_needs_reset:
            self._tracker.reset(p)
            self._tracker_needs_reset = False
        s_k = self._tracker.update(p)
        d_goal = p - self._goal_path.points[-1]
        dist_goal = math.sqrt(float(d_goal @ d_goal))
        remaining = self._path.length - s_k
        stalled = self._stall.update(t, s_k) and remaining > cfg.goal_tolerance and dist_goal > cfg.goal_tolerance
        if stalled:
            self.stall_events += 1
            if cfg.escape:
                t_plan, c_plan = time.perf_counter(), time.thread_time()
                detour = plan_detour(self._path, s_k, x, self._obstacles, cfg)
                if detour is not None:
                    self.escapes += 1
                    self._activate_path(ArcLengthPath(detour), p_now=p)
                    s_k = self._tracker.s
                # re-routing is a rare planning event, not part of the solver's per-step time
                self.last_replan_ms = (time.perf_counter() - t_plan) * 1e3
                t0 += time.perf_counter() - t_plan
                t_ref += time.perf_counter() - t_plan
                self._cpu0 += time.thread_time() - c_plan

        if cfg.disturbance_observer:
            self._update_disturbance(t, x)

        pref = self._z_pref
        horizon_reference_into(self._path, s_k, cfg.speed * cfg.dt, N, cfg.dt, pref[:, P], pref[:, V], pref[:, Q],
                               yaw_fallback=yaw_of(x[Q]))
        self._select_obstacles(p)
        self._z_a_ext[:] = self.a_ext
        t_solve = time.perf_counter()
        self._stage_s[0] = t_solve - t_ref

        self._warm_start(t, x)
        if self.solver_name == "rti":
            w, ok, status = self._solve_rti(x)
        else:
            w, ok, status = self._solve_ipopt(x)
        self._stage_s[1] = time.perf_counter() - t_solve
        self._last_t = t
        if not ok:
            return self._fallback(x, status, t0)
        self._w = w
        self._last_ok_t = t
        # np.minimum/np.maximum rather than np.clip, whose Python wrapper costs ~8 µs a call (three per step)
        u = np.minimum(np.maximum(w[NX:NZ], self.params.u_min), self.params.u_max)
        self._prev_meas = (t, x, u)
        return ControlCommand(u=u, ok=True, status="ok", solve_ms=(time.perf_counter() - t0) * 1e3,
                              horizon_x=self._horizon_x(), progress_s=s_k, path_length=self._path.length,
                              stalled=stalled, distance_to_goal=dist_goal, escapes=self.escapes)

    def _update_disturbance(self, t: float, x: np.ndarray) -> None:
        """a_ext ← low-pass of (measured − predicted) acceleration over the last control period.

        The prediction uses the model with the thrust we commanded, so a heavier vehicle, drag, steady wind
        and thrust loss all show up as a slowly varying world-frame acceleration bias that the OCP then
        compensates (offset-free tracking). Motor lag makes short transients of the innovation; the
        low-pass time constant keeps those out of the estimate."""
        prev = self._prev_meas
        if prev is None:
            return
        t_prev, x_prev, u_prev = prev
        h = t - t_prev
        if not 0.0 < h <= 0.1:
            self._prev_meas = None
            return
        a_meas = (x[V] - x_prev[V]) / h
        # the model's acceleration on Python floats (the v̇ rows of dynamics_generic, the only ones used here)
        u = u_prev.tolist()
        acc = rotate_generic(x_prev[Q].tolist(), [0.0, 0.0, (u[0] + u[1] + u[2] + u[3]) / self.params.mass])
        innovation = a_meas - np.array([acc[0], acc[1], acc[2] - self.params.gravity])
        k = min(1.0, h / self.cfg.dob_time_constant)
        self.a_ext = np.minimum(np.maximum(self.a_ext + k * (innovation - self.a_ext), -self.cfg.dob_max),
                                self.cfg.dob_max)

    def _warm_start(self, t: float, x: np.ndarray) -> None:
        """Write the linearisation point into the packed parameters: the previous solution shifted by the
        elapsed time (linear interpolation between nodes); on the first step (or after a long gap) a hover
        trajectory at the measured state."""
        N = self.N
        w = self._z[self._pack.w]
        if self._w is None or self._last_ok_t is None or not (0 <= t - self._last_ok_t <= 0.5):
            Z = w[: N * NZ].reshape(N, NZ)
            Z[:, :NX] = x
            Z[:, NX:] = self.params.hover_thrust
            w[N * NZ:] = x
        else:
            prev, nxt = self._prev_nodes, self._next_nodes
            prev[:N] = self._w[: N * NZ].reshape(N, NZ)
            prev[N, :NX] = self._w[N * NZ:]
            prev[N, NX:] = prev[N - 1, NX:]  # the last input held
            shift = (t - self._last_ok_t) / self.cfg.dt
            grid = self._node_index + shift
            # node i blends the previous plan's nodes floor(i + shift) and the one after (the last held)
            if shift <= 0.5:
                # the usual case, one control period after the last solve: those are nodes i and i+1, so slices
                # instead of the general gather (the same numbers, fewer numpy calls)
                lo, frac = prev, (grid - self._node_index)[:, None]
                nxt[:N] = prev[1:]
                nxt[N] = prev[N]
                hi = nxt
            else:
                idx = np.minimum(grid.astype(int), N)  # floor: grid >= 0
                lo, hi, frac = prev[idx], prev[np.minimum(idx + 1, N)], (grid - idx)[:, None]
            shifted = lo * (1 - frac) + hi * frac
            q = shifted[:, Q]
            q /= np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
            w[: N * NZ] = shifted[:N].reshape(-1)
            w[N * NZ:] = shifted[N, :NX]
        w[:NX] = x

    def _solve_rti(self, x: np.ndarray):
        # x_0 = x(t) is imposed by Δx_0 = 0 (w[:NX] is the measured state); node-0 state bounds are not
        # imposed — the vehicle is where it is.
        w = self._z[self._pack.w]
        qp, dw = self._qp, self._dw
        for it in range(self.cfg.rti_iterations):
            self._rti_qp.run()  # the QP at w̄, written into the solver's buffers
            status = qp.solve()
            self._dw_x[:] = qp.x[: self.N]
            self._dw_u[:] = qp.u
            dw[self.N * NZ:] = qp.x[self.N]
            if status != 0 or not np.isfinite(dw).all():
                return w.copy(), False, f"qp failed: {STATUS_TEXT.get(status, status)}"
            if it + 1 < self.cfg.rti_iterations:
                w += dw  # the next iteration linearises at the new point (in the packed vector)
            else:
                w = w + dw
        if not np.isfinite(w).all():
            return w, False, "solution not finite"
        return w, True, "ok"

    def _solve_ipopt(self, x: np.ndarray):
        w = self._z[self._pack.w]
        lbx = self._lbw.copy()
        ubx = self._ubw.copy()
        lbx[:NX] = ubx[:NX] = x
        w = np.clip(w, lbx, ubx)
        pk = self._pack
        p = np.concatenate([self._z[pk.pref], self._z[pk.obs], self.a_ext, self._w_st, self._w_tm])
        args = dict(x0=w, p=p, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
        if self._lam_x is not None:
            args.update(lam_x0=self._lam_x, lam_g0=self._lam_g)
        sol = self._nlp(**args)
        stats = self._nlp.stats()
        w_new = np.asarray(sol["x"]).reshape(-1)
        if not stats.get("success", False) or not np.all(np.isfinite(w_new)):
            status = stats.get("return_status", "unknown")
            # IPOPT stopping at max_iter still gives a usable, feasible-ish iterate for a baseline; be strict
            return w, False, f"ipopt: {status}"
        self._lam_x = np.asarray(sol["lam_x"]).reshape(-1)
        self._lam_g = np.asarray(sol["lam_g"]).reshape(-1)
        return w_new, True, "ok"
