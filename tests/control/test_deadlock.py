import numpy as np

from control.closed_loop import run_closed_loop
from control.deadlock import StallMonitor, plan_detour
from control.nmpc import NMPCConfig, NMPCController
from control.quadrotor import QuadrotorParams, hover_state
from control.reference import ArcLengthPath
from sim.vehicle import PlantConfig, SimulatedQuadrotor

PARAMS = QuadrotorParams()


def test_stall_monitor_flags_only_flat_progress():
    m = StallMonitor(window=1.0, min_progress=0.1)
    flags = [m.update(t, 0.5 * t) for t in np.arange(0, 3, 0.01)]
    assert not any(flags)
    m.reset()
    flags = [m.update(t, 0.02 * t) for t in np.arange(0, 3, 0.01)]
    assert any(flags)


def test_detour_goes_around_blocking_cylinder_and_rejoins():
    cfg = NMPCConfig(codegen=False)
    path = ArcLengthPath(np.array([[-1.5, 0, 1], [1.5, 0, 1]], float))
    cyl = np.array([[0.0, 0.0, 0.2, 2.0]])
    x = hover_state((-0.55, 0.03, 1.0))
    s_k = path.project(x[:3])[0]
    wp = plan_detour(path, s_k, x, cyl, cfg)
    assert wp is not None
    detour = ArcLengthPath(wp)
    pts = detour.position(np.linspace(0, detour.length, 400))
    clear = np.hypot(pts[:, 0], pts[:, 1]) - 0.2
    assert np.all(clear[5:] > cfg.obstacle.inflation)  # after leaving the vehicle, outside the safe disk
    assert np.allclose(wp[-1], [1.5, 0, 1])
    # nothing blocks: no detour
    assert plan_detour(path, s_k, x, np.array([[0.0, 1.2, 0.2, 2.0]]), cfg) is None
    # a low obstacle the vehicle flies over does not block
    assert plan_detour(path, s_k, x, np.array([[0.0, 0.0, 0.2, 0.5]]), cfg) is None


def test_escape_reaches_goal_where_plain_nmpc_stalls():
    """A cylinder dead on the path: without escape the NMPC hovers in front of it (the paper's failure);
    with the stall-triggered re-route it reaches the goal without touching the obstacle."""
    cyl = [(0.0, 0.0, 0.2, 2.0)]
    wp = np.array([[-1.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    out = {}
    for escape in (False, True):
        cfg = NMPCConfig(codegen=False, horizon=20, escape=escape, speed=0.8)
        ctrl = NMPCController(PARAMS, cfg)
        ctrl.set_obstacles(cyl)
        ctrl.set_path(wp)
        plant = SimulatedQuadrotor(PARAMS, PlantConfig(wind_std=0.0, rate_hz=500), seed=0, cylinders=cyl)
        plant.reset(hover_state(wp[0]))
        res = run_closed_loop(ctrl, plant, period=0.02, t_end=9.0 if escape else 4.0,
                              done=lambda t, x: np.linalg.norm(x[:3] - wp[-1]) < 0.15)
        out[escape] = (res, ctrl, plant)
    res, ctrl, plant = out[False]
    assert res.exit == "timeout" and ctrl.stall_events > 0 and ctrl.escapes == 0
    assert res.x[-1, 0] < 0.0  # stuck before the obstacle
    res, ctrl, plant = out[True]
    assert res.exit == "goal", (res.x[-1], ctrl.stall_events)
    assert ctrl.escapes >= 1
    assert not plant.collided and plant.min_clearance > 0.0


def test_a_detour_beside_the_fence_stays_inside_it():
    """The onboard node's state bounds reach 0.25 m past its geofence (room for a vehicle pushed outside); a
    detour planned through that room put the vehicle past the breach tolerance and the node held. With the
    node's inset the detour stays inside the fence proper, on the open side of the obstacle."""
    fence = 1.3
    room = 0.25
    cfg = NMPCConfig(codegen=False, geofence_min=(-fence - room, -fence - room, 0.05),
                     geofence_max=(fence + room, fence + room, 2.6))
    path = ArcLengthPath(np.array([[-1.0, -1.1, 1], [1.0, -1.1, 1]], float))  # 0.2 m inside the fence
    cyl = np.array([[0.0, -0.8, 0.2, 2.0], [0.0, -0.3, 0.3, 2.0]])           # blocked, the north side too
    x = hover_state((-0.55, -1.1, 1.0))
    s_k = path.project(x[:3])[0]
    loose = plan_detour(path, s_k, x, cyl, cfg)
    inset = plan_detour(path, s_k, x, cyl, cfg.model_copy(update={"detour_fence_inset": room + 0.05}))
    assert loose is not None and inset is not None
    assert np.min(loose[:, 1]) < -fence - 0.15  # through the room past the breach tolerance: the node holds
    assert np.all(np.abs(inset[:, :2]) <= fence - 0.05 + 1e-9)
