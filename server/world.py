"""Where the server's world comes from: a real site's file, a scenario file, or a generated arena.

``WorldSpec`` names a world (a site file, or scenario + seed); ``build_context(spec)`` turns it into a
``tools.context.ToolContext``. A ``kind: lab`` site file (``world.site``, docs/site.md) gives the site's cameras,
motion capture and drone (``tools.site.site_context``); a ``kind: sim`` one is the simulated arena and becomes
the scenario + seed it names (``world_spec``), so it runs exactly as ``serve`` with no site. A scenario is a name
(``sim/scenarios/<name>.yaml``, e.g. 'scenario1') or a path to such a file, read by ``sim.scenario.load_scenario``;
its ``seed`` picks the trial. With no scenario the world is ``sim.generators.generate_arena(seed)`` (the paper's
scenario-1 objects) with the drone at the arena's start.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field, field_serializer


class WorldSpec(BaseModel):
    scenario: str | None = Field(default=None, description="scenario name or file; None = generated arena")
    seed: int = Field(default=0, description="seed of the scene and the simulated sensors")
    site: Path | None = Field(default=None, exclude_if=lambda v: v is None,
                              description="a kind: lab site file; None = the simulated arena")

    @field_serializer("site")
    def _site_name(self, site: Path | None) -> str | None:
        return None if site is None else site.name  # what health and events show: never the server's folders


def world_spec(*, site: Path | None = None, scenario: str | None = None, seed: int = 0) -> WorldSpec:
    """The world ``serve``/``mcp``/``demo`` start with: a site file's (read and checked now, so a bad one stops the
    command before anything starts; ``world.site.SiteError`` says which field), else the scenario + seed."""
    if site is None:
        return WorldSpec(scenario=scenario, seed=seed)
    from world.site import SimSite, load_site

    loaded = load_site(site)
    if isinstance(loaded, SimSite):  # the embedded default: the same spec as no site at all
        return WorldSpec(scenario=loaded.scenario, seed=loaded.seed)
    return WorldSpec(site=Path(site).resolve())


class UnknownScenario(LookupError):
    pass


def load_scene(spec: WorldSpec, drones: int = 1) -> tuple[Any, tuple[float, float, float], float | None]:
    """(scene, drone_start [m], drone_yaw [rad] or None for the default) of ``spec``. A scenario's ``seed`` picks
    its trial (``Scenario.trial(seed)``). A generated arena for ``drones`` > 1 keeps every start pad of
    :func:`arena_pads` free of objects (a scenario's fleet gets its pads from :func:`fleet_pads`)."""
    if spec.scenario is None:
        from sim.generators import ARENA_START_XY, generate_arena

        pads = [(x, y, PAD_CLEAR_M) for x, y, _ in arena_pads(drones)]
        # a fleet's pads take floor: one distractor fewer keeps every seed placeable (40 of 40 seeds, 23 with 3)
        scene = generate_arena(spec.seed, keep_clear=pads, n_distractors=3 if drones == 1 else FLEET_DISTRACTORS)
        return scene, (float(ARENA_START_XY[0]), float(ARENA_START_XY[1]), 0.0), None
    from sim.scenario import ScenarioError, load_scenario

    try:
        trial = load_scenario(spec.scenario).trial(spec.seed)
    except ScenarioError as exc:
        raise UnknownScenario(str(exc)) from exc
    start = [float(v) for v in trial.drone_start]
    return trial.scene, (start[0], start[1], start[2] if len(start) > 2 else 0.0), float(trial.drone_yaw)


PAD_SPACING_M = 1.12  # centre to centre between start pads: more than the sky's reserved separation (1.1 m)
FLEET_DISTRACTORS = 2  # clutter objects of a fleet's generated arena (a single drone's has 3)
SIDE_PAD_DX_M, SIDE_PAD_DY_M = 0.95, 0.6  # the side pads of a generated arena, from its start: 1.12 m away
PAD_CLEAR_M = 0.45   # an object's footprint keeps this far from a pad (the generated arena's start keeps as much)


def arena_pads(n: int) -> list[tuple[float, float, float]]:
    """Start pads of a generated arena's fleet: the single-drone start first (a one-drone fleet starts where a
    single drone does), then one each side of it, inside the top camera's view (the paper's camera covers the 2 x 2
    m middle of the arena; a path planned from the top view starts in it) and ``PAD_SPACING_M`` or more apart."""
    from sim.generators import ARENA_START_XY

    x0, y0 = float(ARENA_START_XY[0]), float(ARENA_START_XY[1])
    pads = [(x0, y0, 0.0), (x0 - SIDE_PAD_DX_M, y0 + SIDE_PAD_DY_M, 0.0), (x0 + SIDE_PAD_DX_M, y0 + SIDE_PAD_DY_M, 0.0)]
    if n > len(pads):
        raise ValueError(f"the generated arena has room for {len(pads)} start pads in its top camera's view, not "
                         f"{n}: fly at most {len(pads)} drones, or give a scenario whose scene is larger")
    return pads[:n]


def fleet_pads(scene: Any, first: tuple[float, float, float], n: int, *,
               spacing_m: float = PAD_SPACING_M) -> list[tuple[float, float, float]]:
    """``n`` start pads on the floor of ``scene``: ``first`` (the scene's own start), then free floor points at
    least ``spacing_m`` from every pad so far and ``PAD_CLEAR_M`` from obstacles and walls, nearest to ``first``
    first (the drones start together, as in a lab). ValueError when the scene has no room for them."""
    import numpy as np

    from tools.context import ObstacleMap

    pads = [tuple(float(v) for v in first)]
    a = scene.arena
    xs = np.arange(a.xmin + PAD_CLEAR_M, a.xmax - PAD_CLEAR_M + 1e-9, 0.05)
    ys = np.arange(a.ymin + PAD_CLEAR_M, a.ymax - PAD_CLEAR_M + 1e-9, 0.05)
    grid = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    free = grid[ObstacleMap.from_scene(scene).clearance(grid, z_flight=1.0) >= PAD_CLEAR_M]
    free = free[np.argsort(np.hypot(*(free - np.asarray(first[:2])).T), kind="stable")]
    for xy in free:
        if len(pads) == n:
            break
        if all(np.hypot(xy[0] - p[0], xy[1] - p[1]) >= spacing_m for p in pads):
            pads.append((float(xy[0]), float(xy[1]), 0.0))
    if len(pads) < n:
        raise ValueError(f"the scene has room for {len(pads)} start pads {spacing_m} m apart, not {n}")
    return pads


def fleet_ids(n: int, first: str = "drone0") -> list[str]:
    """``drone0`` ... ``drone{n-1}`` (one drone keeps the configured id)."""
    return [first] if n == 1 else [f"drone{i}" for i in range(n)]


def build_fleet(spec: WorldSpec, drones: int, *, detector_backend: str = "offline",
                detector_model_dir: Path | None = None, allow_downloads: bool = False,
                processes: bool = True, min_separation_m: float = 0.75) -> dict[str, Any]:
    """Tool contexts of ``drones`` (>= 2) simulated drones in the world of ``spec``, by id: one simulated clock,
    one sky, each onboard node its own process joined through a zenoh router unless ``processes`` is off
    (``tools.simulated.simulated_fleet``). A real site's fleet comes from its file instead."""
    from tools.simulated import simulated_fleet

    if spec.site is not None:
        raise ValueError("a lab site's drones are the ones its file lists; --drones is for the simulated arena")
    cfg = _tool_config(detector_backend=detector_backend, detector_model_dir=detector_model_dir,
                       allow_downloads=allow_downloads)
    scene, start, _ = load_scene(spec, drones)
    pads = arena_pads(drones) if spec.scenario is None else fleet_pads(scene, start, drones)
    starts = dict(zip(fleet_ids(drones), pads))
    return simulated_fleet(scene, starts, seed=spec.seed, config=cfg, processes=processes,
                           min_separation_m=min_separation_m).contexts


def build_context(spec: WorldSpec, *, detector_backend: str = "offline", detector_model_dir: Path | None = None,
                  allow_downloads: bool = False, fly: bool = True, link_certs: Path | None = None,
                  vehicle: str = "sim") -> Any:
    """The ``ToolContext`` of ``spec``: a real site's, or the simulated one; ``link_certs`` (a ``keys init`` folder)
    puts the simulated drone's loopback link behind mutual TLS + access control, and is a real site's certificates
    when its file names none; ``vehicle='betaflight-sitl'`` flies the simulated drone through Betaflight SITL
    (real time) instead of straight into the plant."""
    cfg = _tool_config(detector_backend=detector_backend, detector_model_dir=detector_model_dir,
                       allow_downloads=allow_downloads)
    if spec.site is not None:
        from tools.site import site_context
        from world.site import LabSite, load_site

        site = load_site(spec.site)
        if not isinstance(site, LabSite):  # world_spec turns a sim site into a scenario spec
            raise ValueError(f"{spec.site}: a kind: sim site is the simulated arena; pass it through world_spec")
        return site_context(site, config=cfg, link_certs=link_certs)  # the site's own certificates come first
    from tools.simulated import simulated_context

    scene, start, yaw = load_scene(spec)
    extra = {} if yaw is None else {"drone_yaw": yaw}  # a scenario's start heading; generated arenas have none
    if link_certs is not None:
        extra["drone_kwargs"] = {"certs": link_certs}
    return simulated_context(scene, seed=spec.seed, drone_start=start, config=cfg, fly=fly, vehicle=vehicle, **extra)


def drone_ids(spec: WorldSpec, drones: int = 1, default_id: str = "drone0") -> list[str]:
    """The ids of the drones a server flies in ``spec``: a lab site's, as its file lists them; else
    ``drones`` simulated ones (one keeps ``default_id``)."""
    if spec.site is not None:
        from world.site import LabSite, load_site

        site = load_site(spec.site)
        if isinstance(site, LabSite):
            return [entry.id for entry in site.drone_entries()]
    return fleet_ids(drones, default_id)


def build_contexts(spec: WorldSpec, ids: list[str], **kwargs: Any) -> dict[str, Any]:
    """The tool context of each drone of ``ids`` (:func:`drone_ids`) in ``spec``, by id: a lab site's from its
    file, one simulated drone (:func:`build_context`), or a simulated fleet (:func:`build_fleet`)."""
    if spec.site is not None and len(ids) > 1:
        from tools.site import site_contexts
        from world.site import load_site

        from tools.navigation.sky import share_sky

        contexts = site_contexts(load_site(spec.site), link_certs=kwargs.get("link_certs"), config=_tool_config(**{
            k: v for k, v in kwargs.items() if k in ("detector_backend", "detector_model_dir", "allow_downloads")}))
        share_sky(contexts)  # the ground's layer; each onboard node keeps clear of the others itself (--fleet)
        return contexts
    if len(ids) == 1:
        return {ids[0]: build_context(spec, **kwargs)}
    kwargs.pop("link_certs", None)  # the fleet's simulated nodes sit on the ground's loopback router
    return build_fleet(spec, len(ids), **kwargs)


def _tool_config(*, detector_backend: str = "offline", detector_model_dir: Path | None = None,
                 allow_downloads: bool = False) -> Any:
    from tools.context import ToolConfig

    return ToolConfig(detector=detector_backend, allow_download=allow_downloads,
                      **({"grounding_dino_model": str(detector_model_dir)} if detector_model_dir else {}))


ContextFactory = Callable[[WorldSpec], Any]
