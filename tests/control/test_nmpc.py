"""NMPC tests. They use the CasADi VM (codegen=False) so a fresh clone needs no compiled artefact, and a
short horizon where the behaviour does not depend on it."""

import numpy as np
import pytest

from control.closed_loop import run_closed_loop
from control.nmpc import NMPCConfig, NMPCController, attitude_error_numpy, hover_command
from control.quadrotor import QuadrotorParams, dynamics, hover_state, quat_from_yaw, quat_multiply
from sim.vehicle import PlantConfig, SimulatedQuadrotor

PARAMS = QuadrotorParams()
CFG = NMPCConfig(codegen=False)


def test_attitude_residual_same_for_q_and_minus_q():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        qr = quat_from_yaw(rng.uniform(-np.pi, np.pi))
        assert np.allclose(attitude_error_numpy(q, qr), attitude_error_numpy(-q, qr), atol=1e-12)
    # zero at the reference, and ≈ sin(θ/2)·axis for a small rotation
    qr = quat_from_yaw(0.3)
    assert np.allclose(attitude_error_numpy(qr, qr), 0.0)
    dq = np.array([np.cos(0.05), np.sin(0.05), 0, 0])
    e = attitude_error_numpy(quat_multiply(qr, dq), qr)
    assert np.allclose(e, [np.sin(0.05), 0, 0], atol=1e-6)


def test_symbolic_attitude_residual_is_the_papers_up_to_sign():
    """The OCP leaves out the hemisphere map: same residual up to sign, so the same cost and GN step."""
    import casadi as ca

    from control.nmpc import _attitude_error

    q = ca.SX.sym("q", 4)
    qr = ca.SX.sym("qr", 4)
    f = ca.Function("e", [q, qr], [_attitude_error(q, qr, ca)])
    rng = np.random.default_rng(2)
    for _ in range(10):
        a, b = rng.normal(size=4), rng.normal(size=4)
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        paper = attitude_error_numpy(a, b)
        for qa in (a, -a):
            e = np.asarray(f(qa, b)).ravel()
            assert np.allclose(e, paper) or np.allclose(e, -paper)


@pytest.mark.parametrize("turn_deg", [170.0, -175.0])
def test_turns_of_nearly_half_a_revolution_finish(turn_deg):
    """A yaw error near 180 deg has a restoring pull (a smoothed hemisphere sign once made it a false minimum,
    and a 170 deg turn ended facing exactly away)."""
    from control.quadrotor import yaw_of

    ctrl = NMPCController(PARAMS, CFG)
    h = np.radians(turn_deg)
    ctrl.set_path(np.array([[0.0, 0.0, 1.0], [0.05 * np.cos(h), 0.05 * np.sin(h), 1.0]]))
    plant = SimulatedQuadrotor(PARAMS, PlantConfig(rate_hz=500), seed=1)
    plant.reset(hover_state((0.0, 0.0, 1.0)))
    res = run_closed_loop(ctrl, plant, period=0.02, t_end=4.0)
    err = (float(yaw_of(res.x[-1, 6:10])) - h + np.pi) % (2 * np.pi) - np.pi
    assert abs(np.degrees(err)) < 5.0


@pytest.mark.parametrize("solver", ["rti", "ipopt"])
def test_reaches_step_target_within_bounds(solver):
    cfg = CFG.model_copy(update={"speed": 0.6})
    ctrl = NMPCController(PARAMS, cfg, solver=solver)
    target = np.array([0.8, -0.5, 1.3])
    ctrl.set_path(np.array([[0.0, 0.0, 1.0], target]))
    plant = SimulatedQuadrotor(PARAMS, PlantConfig(rate_hz=500), seed=1)
    plant.reset(hover_state((0.0, 0.0, 1.0)))
    t_end = 1.5 if solver == "ipopt" else 4.0
    res = run_closed_loop(ctrl, plant, period=0.02, t_end=t_end)
    assert res.ok.all(), res.statuses
    assert np.all(res.u[:-1] >= PARAMS.u_min - 1e-9) and np.all(res.u[:-1] <= PARAMS.u_max + 1e-9)
    assert np.all(np.abs(res.x[:, 3:6]) <= cfg.v_max + 0.05)
    if solver == "rti":
        assert np.linalg.norm(res.x[-1, :3] - target) < 0.08
        assert np.linalg.norm(res.x[-1, 3:6]) < 0.1
    else:  # IPOPT is slow; check it is heading to the target on the same OCP
        assert np.linalg.norm(res.x[-1, :3] - target) < 0.6 * np.linalg.norm(target - [0, 0, 1.0])
    # the predicted horizon obeys the geofence
    cmd = ctrl.step(res.t[-1], res.x[-1])
    assert cmd.horizon_x.shape == (cfg.horizon + 1, 13)
    assert np.all(cmd.horizon_x[1:, :3] >= np.asarray(cfg.geofence_min) - 1e-6)
    assert np.all(cmd.horizon_x[1:, :3] <= np.asarray(cfg.geofence_max) + 1e-6)


def test_hover_holds_position_with_ideal_plant():
    ctrl = NMPCController(PARAMS, CFG)
    x0 = hover_state((0.2, 0.1, 1.0), yaw=0.0)
    ctrl.set_path(x0[None, :3])
    plant = SimulatedQuadrotor(PARAMS, PlantConfig.ideal(), seed=0)
    plant.reset(x0)
    res = run_closed_loop(ctrl, plant, period=0.01, t_end=1.0)
    assert np.max(np.linalg.norm(res.x[:, :3] - x0[:3], axis=1)) < 1e-3
    assert np.allclose(res.u[:-1], PARAMS.hover_thrust, atol=1e-3)


def test_failing_solve_returns_safe_command():
    ctrl = NMPCController(PARAMS, CFG)
    ctrl.set_path(np.array([[0, 0, 1.0], [1, 0, 1.0]]))
    x = hover_state((0, 0, 1.0))
    x[4] = np.nan
    cmd = ctrl.step(0.0, x)
    assert not cmd.ok and "invalid state" in cmd.status
    assert np.allclose(cmd.u, PARAMS.hover_thrust)
    # wrong shape: also a typed status, no exception
    cmd = ctrl.step(0.01, np.zeros(5))
    assert not cmd.ok and "13" in cmd.status
    # an exception inside the solver path (broken QP function) is caught and reported
    good = ctrl.step(0.02, hover_state((0, 0, 1.0)))
    assert good.ok
    ctrl._rti_qp = None  # simulate a broken solver
    cmd = ctrl.step(0.03, hover_state((0, 0, 1.0)))
    assert not cmd.ok and cmd.status.startswith("exception")
    assert np.all(np.isfinite(cmd.u)) and np.all(cmd.u >= PARAMS.u_min) and np.all(cmd.u <= PARAMS.u_max)


def test_hover_command_levels_a_tilted_vehicle():
    x = hover_state((0, 0, 1.0))
    x[6:10] = [np.cos(0.15), np.sin(0.15), 0.0, 0.0]  # rolled +0.3 rad
    u = hover_command(PARAMS, x)
    wdot = dynamics(x, u, PARAMS)[10:13]
    assert wdot[0] < 0  # rolls back
    assert np.sum(u) > 4 * PARAMS.hover_thrust  # compensates the tilt
    assert np.allclose(hover_command(PARAMS, None), PARAMS.hover_thrust)


def test_the_fallback_levels_a_30_degree_tilt_in_the_plant_before_it_slides_off():
    """Closed loop with the plant: hover_command alone brings a 30° roll within 5° inside 0.5 s without ringing
    (the first gains took over a second and rang, while a vehicle on the floor tipped over and slid)."""
    from control.quadrotor import tilt_of

    plant = SimulatedQuadrotor(PARAMS, PlantConfig(rate_hz=500), seed=0)
    x0 = hover_state((0.0, 0.0, 1.0))
    x0[6:10] = [np.cos(np.radians(15)), np.sin(np.radians(15)), 0.0, 0.0]
    plant.reset(x0)
    tilts = []
    for _ in range(100):
        plant.step(hover_command(PARAMS, plant.state), 0.01)
        tilts.append(np.degrees(tilt_of(plant.state[6:10])))
    assert max(tilts[50:]) < 5.0
    assert plant.state[2] > 0.8  # held its height within 20 cm


def test_a_vehicle_standing_below_the_fence_floor_keeps_a_feasible_qp():
    """On the floor (z = 0, below the fence's 0.05 m floor) a take-off's first nodes are pinned by the measured
    state, and mocap noise gives a downward velocity: the RTI QP was infeasible at every step (HPIPM 'min step'),
    so the vehicle flew on fallback thrusts until it tipped and slid. The bounds now admit the free response."""
    cfg = NMPCConfig(codegen=False, geofence_min=(-1.5, -1.5, 0.05), geofence_max=(1.5, 1.5, 2.5))
    ctrl = NMPCController(PARAMS, cfg)
    ctrl.set_path(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    rng = np.random.default_rng(3)
    statuses = []
    for k in range(30):  # the floor holds the vehicle while the rotors spin up: the state does not rise
        x = hover_state((0.0, 0.0, 0.0))
        x[2] = rng.normal(0.0, 0.001)
        x[3:6] = rng.normal(0.0, 0.08, 3)  # finite-difference velocity noise of a standing vehicle
        x[5] = -abs(x[5]) - 0.03
        statuses.append(ctrl.step(0.01 * k, x).status)
    assert statuses == ["ok"] * 30, statuses


def test_bad_arguments_raise_typed_errors():
    with pytest.raises(ValueError, match="solver"):
        NMPCController(PARAMS, CFG, solver="acados")
    ctrl = NMPCController(PARAMS, CFG)
    with pytest.raises(ValueError, match="cylinders"):
        ctrl.set_obstacles([(0, 0, -1, 1)])


def test_controller_contract():
    """The API other packages code against: signature and the fields of ControlCommand."""
    import dataclasses
    import inspect

    from control.nmpc import ControlCommand

    sig = inspect.signature(NMPCController.step)
    assert list(sig.parameters) == ["self", "t", "x"]
    fields = {f.name for f in dataclasses.fields(ControlCommand)}
    assert {"u", "ok", "status", "solve_ms", "horizon_x", "progress_s", "path_length", "stalled"} <= fields
    ctrl = NMPCController(PARAMS, CFG)
    ctrl.set_obstacles([(1.0, 1.0, 0.2, 1.5)])
    ctrl.set_path(np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0]]))
    cmd = ctrl.step(0.0, hover_state((0.0, 0.0, 1.0)))
    assert cmd.ok and cmd.status == "ok"
    assert cmd.u.shape == (4,) and cmd.horizon_x.shape == (CFG.horizon + 1, 13)
    assert cmd.path_length == pytest.approx(0.5) and 0.0 <= cmd.progress_s <= cmd.path_length
    assert isinstance(cmd.solve_ms, float) and cmd.solve_ms > 0
    assert cmd.stalled is False
