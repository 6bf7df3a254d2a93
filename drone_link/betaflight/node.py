"""``agentic-diffusion onboard --vehicle betaflight-sitl``: the onboard node flying through Betaflight SITL.

Without ``--sitl-offset`` the node spawns its own flight sim (plant bridge + SITL, :class:`FlightSim`) and stops
it on exit; with ``--sitl-offset N --mocap-port P`` it attaches to one that someone else owns (the fault tests
kill the node and watch the plant land on Betaflight's failsafe). The node runs on the wall clock: the SITL
free-runs in real time.
"""

from __future__ import annotations

import numpy as np

from drone_link.betaflight.adapter import BetaflightVehicleAdapter
from drone_link.betaflight.flight_sim import FlightSim, FlightSimConfig
from drone_link.betaflight.sitl import SitlPorts


def flight_sim_config(scene, start, *, seed: int = 0, start_yaw: float = 0.0) -> FlightSimConfig:
    from drone_link.onboard import _box_of

    return FlightSimConfig(start=tuple(float(v) for v in start), start_yaw=float(start_yaw), seed=seed,
                           cylinders=[tuple(c) for c in scene.obstacle_cylinders()],
                           boxes=[_box_of(w.as_box()) for w in scene.walls])


def build_betaflight_sitl_node(scene, start, *, drone_id: str = "sim0", seed: int = 0, start_yaw: float = 0.0,
                               listen=None, connect=None, session=None, sitl_offset: int | None = None,
                               mocap_port: int | None = None, security=None, log_tap=None):
    """(node, owned flight sim or None). The vehicle starts on the floor at ``start`` (x, y)."""
    from control.quadrotor import QuadrotorParams
    from drone_link.geofence import Geofence
    from drone_link.onboard import OnboardConfig, OnboardNode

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
        cfg = OnboardConfig(drone_id=drone_id, clock="wall", geofence=Geofence.from_arena(scene.arena),
                            obstacles=scene.obstacle_cylinders())
        node = OnboardNode(vehicle, cfg, session=session, listen=listen, connect=connect, security=security,
                           log_tap=log_tap)
    except Exception:
        if owned is not None:
            owned.close()
        raise
    return node, owned
