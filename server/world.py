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


def load_scene(spec: WorldSpec) -> tuple[Any, tuple[float, float, float], float | None]:
    """(scene, drone_start [m], drone_yaw [rad] or None for the default) of ``spec``. A scenario's ``seed`` picks its trial (``Scenario.trial(seed)``)."""
    if spec.scenario is None:
        from sim.generators import ARENA_START_XY, generate_arena

        return generate_arena(spec.seed), (float(ARENA_START_XY[0]), float(ARENA_START_XY[1]), 0.0), None
    from sim.scenario import ScenarioError, load_scenario

    try:
        trial = load_scenario(spec.scenario).trial(spec.seed)
    except ScenarioError as exc:
        raise UnknownScenario(str(exc)) from exc
    start = [float(v) for v in trial.drone_start]
    return trial.scene, (start[0], start[1], start[2] if len(start) > 2 else 0.0), float(trial.drone_yaw)


def build_context(spec: WorldSpec, *, detector_backend: str = "offline", detector_model_dir: Path | None = None,
                  allow_downloads: bool = False, fly: bool = True, link_certs: Path | None = None,
                  vehicle: str = "sim") -> Any:
    """The ``ToolContext`` of ``spec``: a real site's, or the simulated one; ``link_certs`` (a ``keys init`` folder)
    puts the simulated drone's loopback link behind mutual TLS + access control, and is a real site's certificates
    when its file names none; ``vehicle='betaflight-sitl'`` flies the simulated drone through Betaflight SITL
    (real time) instead of straight into the plant."""
    from tools.context import ToolConfig

    cfg = ToolConfig(detector=detector_backend, allow_download=allow_downloads,
                     **({"grounding_dino_model": str(detector_model_dir)} if detector_model_dir else {}))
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


ContextFactory = Callable[[WorldSpec], Any]
