"""The onboard node's vehicle through Betaflight SITL: our plant as the SITL's physics (:mod:`.flight_sim`),
flown by the real firmware. ``agentic-diffusion onboard --vehicle betaflight-sitl``: without ``--sitl-offset`` the
node spawns its own flight sim (plant bridge + SITL) and stops it on exit; with ``--sitl-offset N --mocap-port P``
it attaches to one that someone else owns (the fault tests kill the node and watch the plant land on Betaflight's
failsafe). The node runs on the wall clock: the SITL free-runs in real time."""

from __future__ import annotations

import numpy as np

from drone_link.simulated.flight_sim import FlightSim, FlightSimConfig
from drone_link.vehicles.betaflight.adapter import BetaflightVehicleAdapter
from drone_link.vehicles.betaflight.sitl import SitlPorts


def flight_sim_config(scene, start, *, seed: int = 0, start_yaw: float = 0.0) -> FlightSimConfig:
    return FlightSimConfig(start=tuple(float(v) for v in start), start_yaw=float(start_yaw), seed=seed,
                           cylinders=[tuple(c) for c in scene.obstacle_cylinders()],
                           boxes=scene.wall_boxes())


def open_betaflight_sitl_vehicle(scene, start, *, seed: int = 0, start_yaw: float = 0.0,
                                 sitl_offset: int | None = None, mocap_port: int | None = None):
    """(vehicle adapter, owned flight sim or None); the caller builds the onboard node on the adapter
    (drone_link.onboard.cli.run). The vehicle starts on the floor at ``start`` (x, y)."""
    from control.quadrotor import QuadrotorParams

    start = np.asarray(start, float).reshape(3)
    if start[2] > 0.1:
        raise ValueError("through Betaflight the vehicle starts on the floor (z < 0.1) and arms there")
    owned = None
    if sitl_offset is None:
        owned = FlightSim.start(flight_sim_config(scene, start, seed=seed, start_yaw=start_yaw))
        ports, mocap_port = owned.ports, owned.mocap_port
    else:
        if mocap_port is None:
            raise ValueError("attaching to a running SITL needs its motion-capture port too")
        ports = SitlPorts(sitl_offset)
    try:
        vehicle = BetaflightVehicleAdapter.for_sitl(QuadrotorParams(), ports, mocap_port)
        vehicle.wait_for_pose()
    except Exception:
        if owned is not None:
            owned.close()
        raise
    return vehicle, owned

