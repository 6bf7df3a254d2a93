import numpy as np
import pytest

from control.quadrotor import QuadrotorParams, dynamics, hover_state, rk4_step, tilt_of, yaw_of
from sim.vehicle import STANDING_TILT_DEG, PlantConfig, SimulatedQuadrotor, sphere_clearances

PARAMS = QuadrotorParams()


def test_ideal_plant_matches_model_and_holds_hover():
    plant = SimulatedQuadrotor(PARAMS, PlantConfig.ideal(), seed=0)
    x0 = hover_state((0, 0, 1.0), yaw=0.3)
    plant.reset(x0)
    for _ in range(100):
        x = plant.step(np.full(4, PARAMS.hover_thrust), 0.01)
    assert np.allclose(x, x0, atol=1e-9)
    # a manoeuvre: plant (1 kHz RK4) vs the model integrated with RK4 at 0.5 ms
    plant.reset(x0)
    u = np.array([2.2, 2.5, 2.4, 2.3])
    xm = x0.copy()
    for _ in range(1000):
        xm = rk4_step(lambda a, b: dynamics(a, b, PARAMS), xm, u, 0.0005)
    xp = plant.step(u, 0.5)
    assert np.max(np.abs(xp - xm)) < 1e-5


def test_mismatch_lag_and_wind_change_the_response_deterministically():
    x0 = hover_state((0, 0, 1.0))
    a = SimulatedQuadrotor(PARAMS, PlantConfig(), seed=4)
    b = SimulatedQuadrotor(PARAMS, PlantConfig(), seed=4)
    c = SimulatedQuadrotor(PARAMS, PlantConfig(), seed=5)
    for p in (a, b, c):
        p.reset(x0)
        for _ in range(50):
            p.step(np.full(4, PARAMS.hover_thrust), 0.01)
    assert np.array_equal(a.state, b.state)           # same seed, same flight
    assert not np.allclose(a.state, c.state)          # other gusts
    assert a.state[2] < 1.0                            # heavier plant sinks at the model's hover thrust
    # motor lag: a thrust step is reached with time constant tau
    p = SimulatedQuadrotor(PARAMS, PlantConfig(wind_std=0.0), seed=0)
    p.reset(x0)
    p.step(np.full(4, 4.0), PlantConfig().motor_tau)
    f0 = PARAMS.hover_thrust * PlantConfig().mass_scale
    frac = (p.motor_forces[0] - f0) / (4.0 - f0)
    assert frac == pytest.approx(1 - np.exp(-1), abs=0.01)


def test_free_fall_and_floor():
    p = SimulatedQuadrotor(PARAMS, PlantConfig.ideal(), seed=0)
    p.reset(hover_state((0, 0, 1.0)))
    x = p.step(np.zeros(4), 0.3)  # clipped to u_min: almost free fall
    a = -9.81 + 4 * PARAMS.u_min / PARAMS.mass
    assert x[2] == pytest.approx(1.0 + 0.5 * a * 0.09, abs=1e-6)
    x = p.step(np.zeros(4), 1.0)
    assert x[2] == 0.0 and x[5] >= 0.0


def test_the_floor_holds_a_standing_vehicle_level_until_it_lifts_off():
    """Uneven thrust below the weight (a flight controller spinning up on the floor) neither tilts, turns nor
    slides the vehicle; thrust above the weight lifts it off. A vehicle lying tilted stays tilted (Betaflight
    must still see it so and refuse to arm)."""
    p = SimulatedQuadrotor(PARAMS, PlantConfig.ideal(), seed=0)
    p.reset(hover_state((0.3, -0.2, 0.0), yaw=0.7))
    uneven = np.array([0.6, 0.2, 0.6, 0.2]) * PARAMS.hover_thrust  # a rolling torque, 40 % of the weight
    for _ in range(100):
        x = p.step(uneven, 0.01)
    assert x[2] == 0.0 and np.allclose(x[:2], [0.3, -0.2], atol=1e-9)
    assert abs(yaw_of(x[6:10]) - 0.7) < 1e-9 and np.allclose(x[6:10], hover_state((0, 0, 0), yaw=0.7)[6:10])
    assert np.allclose(x[10:13], 0.0)
    for _ in range(50):
        x = p.step(np.full(4, 1.3 * PARAMS.hover_thrust), 0.01)
    assert x[2] > 0.05
    tilted = hover_state((0.0, 0.0, 0.0))
    tilted[6:10] = [np.cos(np.radians(20)), np.sin(np.radians(20)), 0.0, 0.0]  # 40 degrees of roll
    p.reset(tilted)
    x = p.step(np.zeros(4), 0.5)
    assert np.allclose(x[6:10], tilted[6:10]) and x[2] == 0.0


def test_the_collision_check_it_skips_misses_no_contact_and_no_new_minimum():
    """The plant skips the exact check while the distance travelled cannot have closed the last clearance; on
    random flights through clutter its contacts and smallest clearance equal an exact check at every step."""
    from sim.vehicle import sphere_clearances

    rng = np.random.default_rng(3)
    cyl = [(rng.uniform(-1, 1), rng.uniform(-1, 1), 0.15, 1.2) for _ in range(6)]
    box = [(0.3, -1.2, 0.0, 0.6, -0.8, 0.9), (-1.0, 0.6, 0.0, -0.6, 1.0, 0.5)]
    p = SimulatedQuadrotor(PARAMS, PlantConfig(), seed=1, cylinders=cyl, boxes=box)
    skipped = 0
    for trial in range(4):
        p.reset(hover_state((rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2), 0.6)))
        exact_min, exact_contacts = p.min_clearance, len(p.contacts)  # the check at reset
        for k in range(300):
            u = PARAMS.hover_thrust * (1.0 + 0.15 * np.sin(0.02 * k + np.arange(4) + trial))
            checked = p._checked
            p.step(u, 0.01)
            skipped += p._checked is checked
            c, b = sphere_clearances(p.state[:3], PARAMS.arm_radius, np.array(cyl), np.array(box))
            exact_min = min(exact_min, c.min(), b.min())
            exact_contacts += int((c < 0).sum() + (b < 0).sum())
        assert p.min_clearance == exact_min
        assert len(p.contacts) == exact_contacts
    assert skipped > 100  # the broad phase did skip: this compares two paths, not one


def test_collision_detection_cylinders_and_boxes():
    cyl = [(1.0, 0.0, 0.2, 1.5)]
    box = [(-1.2, -0.2, 0.0, -0.8, 0.2, 1.0)]
    p = SimulatedQuadrotor(PARAMS, PlantConfig.ideal(), seed=0, cylinders=cyl, boxes=box)
    p.reset(hover_state((0.0, 0.0, 1.0)))
    assert not p.collided and p.min_clearance == pytest.approx(0.8 - 0.18)
    p.reset(hover_state((0.75, 0.0, 1.0)))  # 0.25 from the axis, 0.05 from the surface
    assert p.collided and p.contacts[0].kind == "cylinder"
    assert p.contacts[0].depth == pytest.approx(0.18 - 0.05)
    assert p.contacts[0].position == pytest.approx((0.75, 0.0, 1.0))  # where it happened, for benchmark records
    p.reset(hover_state((1.0, 0.0, 1.8)))   # above the top by 0.3 > radius
    assert not p.collided
    p.reset(hover_state((-0.7, 0.0, 0.5)))  # 0.1 from the box face
    assert p.collided and p.contacts[0].kind == "box"
    cd, bd = sphere_clearances(np.array([0.0, 0, 1.0]), 0.18, np.array(cyl, float), np.array(box, float))
    assert cd[0] == pytest.approx(0.62) and bd[0] == pytest.approx(0.62)


def test_bad_state_and_commands_are_handled():
    p = SimulatedQuadrotor(PARAMS, PlantConfig(), seed=0)
    with pytest.raises(ValueError, match="13"):
        p.reset(np.zeros(7))
    p.reset(hover_state((0, 0, 1.0)))
    x = p.step(np.array([np.nan, 1, 1, 1]), 0.01)
    assert np.all(np.isfinite(x))
    with pytest.raises(ValueError):
        PlantConfig(rate_hz=100)


def _numpy_plant_period(plant: SimulatedQuadrotor, x, f, wind, u, dt, noise):
    """The plant's model written out in numpy (RK4 substeps, motor lag, drag, OU wind, floor): the oracle for the
    compiled substep."""
    from control.quadrotor import NUMPY, dynamics_generic

    cfg, n_sub = plant.config, len(noise)
    h = dt / n_sub
    decay = np.exp(-h / cfg.wind_tau)
    gust = cfg.wind_std * np.sqrt(1 - decay**2)
    mean = np.asarray(cfg.wind_mean)

    def deriv(z):
        xx, ff = z[:13], z[13:]
        a_drag = np.asarray(cfg.drag) * (wind - xx[3:6]) / plant.mass
        xd = dynamics_generic(xx, ff, plant.params, NUMPY, mass=plant.mass, inertia=plant.inertia, a_ext=a_drag)
        return np.concatenate([xd, (u - ff) / cfg.motor_tau])

    z = np.concatenate([x, f])
    for k in range(n_sub):
        z_before = z.copy()
        k1 = deriv(z)
        k2 = deriv(z + 0.5 * h * k1)
        k3 = deriv(z + 0.5 * h * k2)
        k4 = deriv(z + h * k3)
        z = z + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
        z[6:10] /= np.linalg.norm(z[6:10])
        if z[2] < 0:
            z[2] = 0.0
            z[3:6] = [0.5 * z[3], 0.5 * z[4], max(z[5], 0.0)]
            if tilt_of(z_before[6:10]) <= np.radians(STANDING_TILT_DEG):  # standing: down level, heading kept
                yaw = yaw_of(z_before[6:10])
                z[6:10] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
            else:                                            # lying tilted: as it lies
                z[6:10] = z_before[6:10]
            z[10:13] = 0.0
        wind = mean + decay * (wind - mean) + gust * noise[k]
    return z[:13], z[13:], wind


def test_compiled_plant_matches_the_numpy_model_with_lag_drag_wind_and_floor():
    plant = SimulatedQuadrotor(PARAMS, PlantConfig(), seed=11)
    plant.reset(hover_state((0.2, -0.1, 0.02)))
    rng = np.random.default_rng(11)  # the plant's own wind stream, replayed for the oracle
    rng.standard_normal(3)  # reset() drew the initial gust
    x, f, wind = plant.state, plant.motor_forces, plant.wind
    for k in range(40):
        u = PARAMS.hover_thrust * (0.6 if k < 10 else 1.3) + 0.2 * np.sin(np.arange(4) + k)
        u = np.clip(u, PARAMS.u_min, PARAMS.u_max)
        noise = rng.standard_normal((10, 3))
        x, f, wind = _numpy_plant_period(plant, x, f, wind, u, 0.01, noise)
        plant.step(u, 0.01)
        assert np.allclose(plant.state, x, atol=1e-10) and np.allclose(plant.wind, wind, atol=1e-12)
    assert np.allclose(plant.motor_forces, f, atol=1e-10)


def test_a_chunk_of_substeps_in_one_call_equals_the_substeps_one_by_one():
    from sim.vehicle import SUBSTEP_CHUNK

    p = SimulatedQuadrotor(PARAMS, PlantConfig(rate_hz=500.0), seed=2)
    p.reset(hover_state((0.0, 0.0, 1.0)))
    b = p._buffers()
    rng = np.random.default_rng(0)
    z0, wind0 = np.concatenate([p.state, p.motor_forces]), p.wind
    gusts = rng.standard_normal((SUBSTEP_CHUNK, 3))
    b.z[:], b.u[:], b.wind[:], b.h[0] = z0, PARAMS.hover_thrust * np.array([1.2, 0.9, 1.1, 0.8]), wind0, 0.002
    for k in range(SUBSTEP_CHUNK):
        b.noise[0] = gusts[k]
        b.run(1)
        b.z[:], b.wind[:] = b.z_next, b.wind_next
    one_by_one = b.z.copy(), b.wind.copy()
    b.z[:], b.wind[:], b.noise[:] = z0, wind0, gusts
    b.run(SUBSTEP_CHUNK)
    assert np.array_equal(b.z_next, one_by_one[0]) and np.array_equal(b.wind_next, one_by_one[1])
    assert not np.allclose(one_by_one[0][:13], z0[:13])  # the vehicle moved: two equal non-trivial results
