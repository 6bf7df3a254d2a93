"""The direct HPIPM binding against independent solvers: a dense KKT solve (no active bounds) and qpOASES
through CasADi (active bounds), and the NMPC's stage blocks against the sparse QP they were cut from."""

import casadi as ca
import numpy as np
import pytest

from control.hpipm import IpmOptions, OcpQp

N, NXS, NUS = 6, 3, 2


def _random_ocp(rng):
    """A random convex OCP QP in HPIPM's stage form, plus the same QP as one sparse problem over
    w = [x0 u0 x1 u1 … xN] (H, g, equality rows Aeq w = beq)."""
    A = rng.normal(scale=0.5, size=(N, NXS, NXS)) + np.eye(NXS)
    B = rng.normal(size=(N, NXS, NUS))
    b = rng.normal(scale=0.1, size=(N, NXS))
    Q, S, R, q, r = [], [], [], [], []
    for k in range(N + 1):
        nu = NUS if k < N else 0
        M = rng.normal(size=(NXS + nu, NXS + nu))
        H = M @ M.T + 0.5 * np.eye(NXS + nu)  # z_k = [x_k; u_k]
        Q.append(H[:NXS, :NXS])
        S.append(H[NXS:, :NXS])
        R.append(H[NXS:, NXS:])
        q.append(rng.normal(size=NXS))
        r.append(rng.normal(size=nu))
    nz = NXS + NUS
    nw = N * nz + NXS
    H = np.zeros((nw, nw))
    g = np.zeros(nw)
    for k in range(N + 1):
        i = k * nz
        H[i:i + NXS, i:i + NXS] = Q[k]
        g[i:i + NXS] = q[k]
        if k < N:
            H[i + NXS:i + nz, i + NXS:i + nz] = R[k]
            H[i + NXS:i + nz, i:i + NXS] = S[k]
            H[i:i + NXS, i + NXS:i + nz] = S[k].T
            g[i + NXS:i + nz] = r[k]
    Aeq = np.zeros((N * NXS, nw))
    beq = np.zeros(N * NXS)
    for k in range(N):  # A_k x_k + B_k u_k − x_{k+1} = −b_k
        rows = slice(k * NXS, (k + 1) * NXS)
        Aeq[rows, k * nz:k * nz + NXS] = A[k]
        Aeq[rows, k * nz + NXS:(k + 1) * nz] = B[k]
        Aeq[rows, (k + 1) * nz:(k + 1) * nz + NXS] = -np.eye(NXS)
        beq[rows] = -b[k]
    return {"A": A, "B": B, "b": b, "Q": Q, "S": S, "R": R, "q": q, "r": r}, (H, g, Aeq, beq)


def _load(qp: OcpQp, blocks) -> None:
    """Stage matrices into the solver's column-major buffers (block[k][j][i] = M_k[i, j])."""
    qp.A[:] = np.transpose(blocks["A"], (0, 2, 1))
    qp.B[:] = np.transpose(blocks["B"], (0, 2, 1))
    qp.b[:] = blocks["b"]
    qp.Q[:] = np.transpose(np.stack(blocks["Q"]), (0, 2, 1))
    qp.S[:] = np.transpose(np.stack(blocks["S"][:N]), (0, 2, 1))
    qp.R[:] = np.transpose(np.stack(blocks["R"][:N]), (0, 2, 1))
    qp.q[:] = np.stack(blocks["q"])
    qp.r[:] = np.stack(blocks["r"][:N])


def _w(qp: OcpQp) -> np.ndarray:
    return np.concatenate([np.concatenate([qp.x[k], qp.u[k]]) for k in range(N)] + [qp.x[N]])


def test_without_active_bounds_the_solution_is_the_kkt_solution():
    rng = np.random.default_rng(0)
    blocks, (H, g, Aeq, beq) = _random_ocp(rng)
    qp = OcpQp(N, NXS, NUS)
    _load(qp, blocks)
    qp.lbx[:], qp.ubx[:], qp.lbu[:], qp.ubu[:] = -1e3, 1e3, -1e3, 1e3
    assert qp.solve() == 0 and qp.iterations > 0
    m = Aeq.shape[0]
    kkt = np.block([[H, Aeq.T], [Aeq, np.zeros((m, m))]])
    w = np.linalg.solve(kkt, np.concatenate([-g, beq]))[: H.shape[0]]
    assert np.allclose(_w(qp), w, atol=1e-6)


def test_with_active_bounds_it_agrees_with_qpoases():
    rng = np.random.default_rng(1)
    blocks, (H, g, Aeq, beq) = _random_ocp(rng)
    # converged tightly: at the NMPC's tolerances (stationarity 1e-5) the iterate is within ~1e-4 of the optimum
    tight = IpmOptions(mode="robust", iter_max=100, tol_stat=1e-10, tol_eq=1e-10, tol_ineq=1e-10, tol_comp=1e-10)
    qp = OcpQp(N, NXS, NUS, tight)
    _load(qp, blocks)
    qp.lbx[:], qp.ubx[:] = -0.3, 0.3
    qp.lbu[:], qp.ubu[:] = -0.2, 0.2
    qp.lbx[0], qp.ubx[0] = 0.1, 0.1  # a fixed initial state, as the NMPC imposes Δx_0 = 0
    assert qp.solve() == 0
    lb = np.concatenate([np.concatenate([qp.lbx[k], qp.lbu[k]]) for k in range(N)] + [qp.lbx[N]])
    ub = np.concatenate([np.concatenate([qp.ubx[k], qp.ubu[k]]) for k in range(N)] + [qp.ubx[N]])
    ref = ca.conic("ref", "qpoases", {"h": ca.Sparsity.dense(*H.shape), "a": ca.Sparsity.dense(*Aeq.shape)},
                   {"printLevel": "none"})
    sol = ref(h=H, g=g, a=Aeq, lba=beq, uba=beq, lbx=lb, ubx=ub)
    w_ref = np.asarray(sol["x"]).reshape(-1)
    active = (np.isclose(w_ref, lb, atol=1e-7) | np.isclose(w_ref, ub, atol=1e-7))[NXS:]
    assert active.sum() >= 3, "too few active bounds beyond x_0: a weak test"
    assert np.allclose(_w(qp), w_ref, atol=1e-7)


def test_the_nmpc_stage_blocks_are_the_sparse_qp_it_linearises():
    """One RTI step's QP through the controller's HPIPM buffers equals qpOASES on the sparse (H, g, A, b) of
    qp_data at the same point: block cutting, the sign of b and S's orientation are right."""
    from control.nmpc import NMPCConfig, NMPCController, build_qp_data_function, residual_weights
    from control.quadrotor import QuadrotorParams, hover_state

    cfg = NMPCConfig(codegen=False, horizon=8)
    ctrl = NMPCController(QuadrotorParams(), cfg)
    ctrl.set_obstacles([(0.6, 0.1, 0.2, 1.5)])
    ctrl.set_path(np.array([[0.0, 0.0, 1.0], [1.5, 0.0, 1.0]]))
    x = hover_state((0.0, 0.0, 1.0))
    x[3] = 0.3
    for i in range(5):
        assert ctrl.step(0.01 * i, x).ok
    pk = ctrl._pack
    ctrl._rti_qp.run()
    assert ctrl._qp.solve() == 0
    dw = np.concatenate([np.concatenate([ctrl._qp.x[k], ctrl._qp.u[k]]) for k in range(cfg.horizon)]
                        + [ctrl._qp.x[cfg.horizon]])
    qp_data = build_qp_data_function(ctrl.params, cfg, ctrl._fns)
    w_st, w_tm = residual_weights(cfg)
    z = ctrl._z
    H, g, A, b, _, _ = qp_data(z[pk.w], np.reshape(z[pk.pref], (-1, cfg.horizon + 1), order="F"), z[pk.obs],
                               z[pk.a_ext], w_st, w_tm)
    lbx = np.concatenate([ctrl._qp.lbx[k].tolist() + ctrl._qp.lbu[k].tolist() for k in range(cfg.horizon)]
                         + [ctrl._qp.lbx[cfg.horizon].tolist()])
    ubx = np.concatenate([ctrl._qp.ubx[k].tolist() + ctrl._qp.ubu[k].tolist() for k in range(cfg.horizon)]
                         + [ctrl._qp.ubx[cfg.horizon].tolist()])
    ref = ca.conic("ref", "qpoases", {"h": H.sparsity(), "a": A.sparsity()}, {"printLevel": "none"})
    sol = ref(h=H, g=g, a=A, lba=b, uba=b, lbx=lbx, ubx=ubx)
    assert np.allclose(dw, np.asarray(sol["x"]).reshape(-1), atol=1e-5)
    assert np.abs(dw).max() > 1e-3  # the step moves: the comparison is not of two zeros


def test_an_unknown_mode_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="speed_abs"):
        OcpQp(2, 2, 1, IpmOptions(mode="fastest"))
