"""The embedded default's tool context: the simulated arena's cameras and motion capture, and a simulated drone
behind the real ground link. A composition root (docs/architecture.md): the one place in tools/ that reaches
``sim``, so the navigation core and the context itself never import the simulator."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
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
    ctx = ToolContext(source=world, drone=drone, arena=scene.arena, obstacle_map=ObstacleMap.from_scene(scene),
                      config=config, detector=detector, planner_loader=planner_loader,
                      on_close=handle.stop if handle is not None else None, scene=scene)
    ctx.home = tuple(float(v) for v in drone_start)
    return ctx



@dataclass
class SimulatedFleet:
    """The drones of :func:`simulated_fleet`: a tool context per drone, the sky they share, and the simulated
    drones themselves (``sim.drones[id]``: ground truth for benchmarks, never for the tools)."""

    contexts: dict[str, ToolContext]
    sky: Any
    sim: Any


def simulated_fleet(scene: Any, starts: dict[str, tuple[float, float, float]], *, seed: int = 0,
                    config: ToolConfig | None = None, min_separation_m: float = 0.75, processes: bool = False,
                    planner_loader: Callable[[str], Any] | None = None, detector: Any = None) -> SimulatedFleet:
    """One tool context per drone of ``starts`` (id -> start position [m]) in one arena: N simulated drones on
    one simulated clock (``drone_link.simulated.drones.start_sim_fleet``; ``processes``: each onboard node its own
    process, joined through a zenoh router), each drone behind the fleet's one :class:`~tools.navigation.sky.Sky`
    (a path is flown once it keeps ``min_separation_m`` plus the sky's tracking margin from the others'
    reservations), each context with its own cameras (``SimWorld``, seeded ``seed + i``). The detector and the
    planners are loaded once and shared.
    Closing any context stops the whole fleet (they fly in one sky; one cannot go on alone)."""
    from drone_link.simulated.drones import start_sim_fleet
    from sim.world import SimWorld
    from tools.detection import make_detector
    from tools.navigation.sky import share_sky

    config = config or ToolConfig()
    detector = detector if detector is not None else make_detector(config)
    sim = start_sim_fleet(scene, starts, seed=seed, min_separation_m=min_separation_m, processes=processes)
    stopped = threading.Event()

    def stop() -> None:  # once, whichever context closes first
        if not stopped.is_set():
            stopped.set()
            sim.stop()

    contexts: dict[str, ToolContext] = {}
    planners = _SharedLoader(planner_loader)
    for i, (drone_id, handle) in enumerate(sim.drones.items()):
        ctx = ToolContext(source=SimWorld(scene, seed=seed + i), drone=handle.client, arena=scene.arena,
                          obstacle_map=ObstacleMap.from_scene(scene), config=config, detector=detector,
                          planner_loader=planners, on_close=stop, scene=scene)
        ctx.home = tuple(float(v) for v in starts[drone_id])
        contexts[drone_id] = ctx
    return SimulatedFleet(contexts, share_sky(contexts, min_separation_m), sim)


class _SharedLoader:
    """A planner loader whose planners every drone of a fleet shares (weights loaded once)."""

    def __init__(self, loader: Callable[[str], Any] | None) -> None:
        self._loader = loader
        self._planners: dict[str, Any] = {}
        self._lock = threading.Lock()

    def __call__(self, name: str) -> Any:
        with self._lock:
            if name not in self._planners:
                if self._loader is None:
                    from planners import load_planner

                    self._planners[name] = load_planner(name)
                else:
                    self._planners[name] = self._loader(name)
            return self._planners[name]
