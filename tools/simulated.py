"""The embedded default's tool context: the simulated arena's cameras and motion capture, and a simulated drone
behind the real ground link. A composition root (docs/architecture.md): the one place in tools/ that reaches
``sim``, so the navigation core and the context itself never import the simulator."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from drone_link.drone import Drone
from tools.context import ObstacleMap, StandingDrone, ToolConfig, ToolContext


def simulated_context(scene: Any, *, seed: int = 0, drone_start: tuple[float, float, float] = (0.0, 0.0, 0.0),
                      drone_yaw: float = 0.0, config: ToolConfig | None = None, detector: Any = None,
                      fly: bool = True, planner_loader: Callable[[str], Any] | None = None,
                      world_kwargs: dict | None = None, drone_kwargs: dict | None = None,
                      vehicle: str = "sim") -> ToolContext:
    """``sim.world.SimWorld`` for cameras + motion capture and a simulated drone on a sim-clock node
    (``drone_link.simulated.drones.start_sim_drone``) at ``drone_start``, heading ``drone_yaw``; with
    ``vehicle='betaflight-sitl'`` a node flying through Betaflight SITL on the wall clock (``start_sitl_drone``).
    ``fly=False`` gives a drone that stands still there and refuses to fly: enough for the perception and planning
    tools."""
    from drone_link.simulated.drones import start_sim_drone, start_sitl_drone
    from sim.world import SimWorld

    world = SimWorld(scene, seed=seed, **(world_kwargs or {}))
    handle = None
    drone: Drone
    if fly and vehicle == "betaflight-sitl":
        handle = start_sitl_drone(scene, tuple(drone_start), seed=seed, start_yaw=float(drone_yaw),
                                  **(drone_kwargs or {}))
        drone = handle.client
    elif fly:
        handle = start_sim_drone(scene, tuple(drone_start), clock="sim", seed=seed, start_yaw=float(drone_yaw),
                                 **(drone_kwargs or {}))
        drone = handle.client
    else:
        drone = StandingDrone(drone_start, yaw=drone_yaw)
    return ToolContext(source=world, drone=drone, arena=scene.arena, obstacle_map=ObstacleMap.from_scene(scene),
                       config=config, detector=detector, planner_loader=planner_loader,
                       on_close=handle.stop if handle is not None else None, scene=scene)
