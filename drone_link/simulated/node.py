"""The onboard node on the simulated vehicle: the plant and motion-capture models of ``sim`` behind the
:class:`~drone_link.vehicles.simulated.SimVehicleAdapter`. The one place the onboard side reaches the simulator."""

from __future__ import annotations

import argparse
import logging
import sys

import numpy as np

from control.quadrotor import QuadrotorParams, hover_state
from drone_link.onboard import cli
from drone_link.onboard.executive import OnboardConfig
from drone_link.onboard.geofence import Geofence
from drone_link.onboard.node import OnboardNode
from drone_link.transport.link_guard import ZenohLogTap
from drone_link.transport.security import LinkSecurity
from drone_link.vehicles.simulated import SimVehicleAdapter
from sim.mocap import MotionCapture
from sim.vehicle import PlantConfig, SimulatedQuadrotor

log = logging.getLogger(__name__)


def build_sim_node(scene, start_xyz, *, drone_id: str = "drone0", clock: str = "sim", seed: int = 0,
                   plant_config=None, mocap=None, listen=None, connect=None, session=None,
                   mocap_dropouts: list[tuple[float, float]] | None = None,
                   lockstep_timeout: float | None = None, nmpc=None, start_yaw: float = 0.0,
                   fleet: tuple[str, ...] = (), min_separation_m: float = 0.75,
                   security: LinkSecurity | None = None, log_tap: ZenohLogTap | None = None,
                   mode: str = "peer") -> OnboardNode:
    """An onboard node flying the simulated plant in ``scene`` from ``start_xyz`` (z < 0.1: on the floor), heading
    ``start_yaw`` [rad]."""
    params = QuadrotorParams()
    cyl = scene.obstacle_cylinders()
    boxes = scene.wall_boxes()
    plant = SimulatedQuadrotor(params, plant_config or PlantConfig(rate_hz=500.0), seed, cylinders=cyl,
                               boxes=boxes)
    start = np.asarray(start_xyz, float).reshape(3)
    plant.reset(hover_state(tuple(start), yaw=float(start_yaw)))
    if mocap is None:
        mocap = default_mocap(seed, mocap_dropouts)
    vehicle = SimVehicleAdapter(plant, mocap, seed=seed)
    cfg = OnboardConfig(drone_id=drone_id, clock=clock, geofence=Geofence.from_arena(scene.arena), obstacles=cyl,
                        lockstep_timeout=lockstep_timeout, nmpc=nmpc, fleet=tuple(fleet),
                        min_separation_m=min_separation_m)
    return OnboardNode(vehicle, cfg, session=session, listen=listen, connect=connect, security=security,
                       log_tap=log_tap, mode=mode)


def default_mocap(seed: int, dropouts: list[tuple[float, float]] | None = None) -> MotionCapture:
    return MotionCapture(seed=seed, dropouts=list(dropouts or []))


def run(args: argparse.Namespace) -> int:
    """``agentic-diffusion onboard --sim`` (the plant, the default) or ``--vehicle betaflight-sitl``."""
    if not args.sim and args.vehicle == "sim":
        print("pass --sim (the simulated vehicle), --vehicle betaflight-sitl, or --vehicle betaflight-serial for a "
              "real board (see docs/link.md and docs/fc.md)", file=sys.stderr)
        return 2
    scene = cli.load_scene(args)
    start = cli.parse_xyz(args.start)
    if args.vehicle == "betaflight-sitl":
        from drone_link.simulated.betaflight_sitl import open_betaflight_sitl_vehicle

        def make_node(link: dict):  # through Betaflight the node runs on the wall clock: the SITL free-runs
            vehicle, owned = open_betaflight_sitl_vehicle(scene, start, seed=args.seed, start_yaw=args.start_yaw,
                                                          sitl_offset=args.sitl_offset, mocap_port=args.mocap_port)
            try:
                return cli.flight_controller_node(vehicle, scene, args, link), owned
            except Exception:
                if owned is not None:
                    owned.close()
                raise

        return cli.serve(args, make_node)
    dropouts = []
    for d in args.mocap_dropout:
        try:
            a, b = (float(v) for v in d.split(":"))
        except ValueError:
            print(f"--mocap-dropout must look like T0:T1, got {d!r}", file=sys.stderr)
            return 2
        dropouts.append((a, b))
    plant_config = PlantConfig.ideal().model_copy(update={"rate_hz": 500.0}) if args.ideal_plant else None

    def make_sim_node(link: dict):
        return build_sim_node(scene, start, drone_id=args.drone_id, clock=args.clock, seed=args.seed,
                              plant_config=plant_config, mocap_dropouts=dropouts,
                              lockstep_timeout=args.lockstep_timeout, start_yaw=args.start_yaw,
                              fleet=cli.parse_fleet(args), min_separation_m=args.min_separation, **link), None

    return cli.serve(args, make_sim_node)
