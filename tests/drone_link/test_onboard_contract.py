"""Vehicle-adapter contract, geofence enforcement and the CLI entry of the onboard node."""

import numpy as np

from control.quadrotor import QuadrotorParams, hover_state
from drone_link.onboard.geofence import Geofence
from drone_link.simulated.drones import start_sim_drone
from drone_link.vehicles.base import VehicleAdapter, VehicleReading
from drone_link.vehicles.simulated import SimVehicleAdapter
from drone_link.wire.messages import Mode
from server.cli import main
from sim.mocap import MotionCapture
from sim.vehicle import PlantConfig, SimulatedQuadrotor
from world.scene import Scene


def test_sim_adapter_meets_the_vehicle_interface():
    plant = SimulatedQuadrotor(QuadrotorParams(), PlantConfig.ideal().model_copy(update={"rate_hz": 500.0}), 0)
    plant.reset(hover_state((0, 0, 1)))
    ad = SimVehicleAdapter(plant, MotionCapture(seed=1, dropouts=[(0.05, 0.5)]), seed=1)
    assert isinstance(ad, VehicleAdapter)
    r = ad.read(0.0)
    assert isinstance(r, VehicleReading) and r.state.shape == (13,) and abs(np.linalg.norm(r.imu_q) - 1) < 1e-9
    for k in range(1, 20):
        ad.write(np.full(4, ad.params.hover_thrust), k * 0.01, 0.01)
        r = ad.read(k * 0.01)
    # inside the motion-capture dropout the estimate stops ageing forward, the IMU keeps reporting
    assert r.t - r.state_stamp > 0.1 and r.imu_w.shape == (3,)
    assert np.allclose(r.state[:3], [0, 0, 1], atol=0.02)


def test_geofence_breach_holds_inside_the_fence():
    fence = Geofence.from_arena(Scene().arena)
    assert fence.contains([0, 0, 1]) and not fence.contains([1.5, 0, 1])
    assert "outside the geofence" in fence.first_violation(np.array([[0, 0, 1], [0, 3, 1]]))
    # a leg planned from where a drone pushed 3 cm outside hovers starts there: clamped, not refused (scenario 137)
    pts, why = fence.admit_path(np.array([[fence.xmin - 0.03, 0, 1], [0, 0, 1]]), start_tolerance=0.15)
    assert why is None and pts[0][0] == fence.xmin
    assert fence.admit_path(np.array([[fence.xmin - 0.2, 0, 1], [0, 0, 1]]), 0.15)[0] is None  # beyond tolerance
    assert fence.admit_path(np.array([[0, 0, 1], [fence.xmin - 0.03, 0, 1]]), 0.15)[0] is None  # not the start
    h = start_sim_drone(Scene(), (fence.xmax + 0.25, 0.0, 1.0), drone_id="fence", clock="sim")
    try:
        st = h.client.wait_for(lambda s: s.mode is Mode.HOLD, 10)
        assert st is not None
        st = h.client.wait_for(lambda s: fence.contains(s.p) and np.linalg.norm(s.v) < 0.1, 20, sim_timeout_s=8)
        assert st is not None and st.mode is Mode.HOLD
        assert "geofence" in h.client.onboard_info()["cause"]
    finally:
        h.stop()


def test_onboard_cli_needs_an_adapter(capsys):
    assert main(["onboard"]) == 2
    assert "--sim" in capsys.readouterr().err
