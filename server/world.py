"""Where the server's world comes from: a scenario file, or a generated arena.

``WorldSpec`` names a world (scenario + seed); ``build_context(spec)`` turns it into a ``tools.context.ToolContext``.
A scenario is a name (looked up as ``sim/scenarios/<name>.yaml|json``) or a path to a YAML/JSON file holding
either a whole ``sim.scene.Scene`` or ``{scene: {...}, drone_start: [x, y, z], ...}``; with no scenario the world is
``sim.generators.generate_arena(seed)`` (the paper's scenario-1 objects) with the drone at the arena's start
point. When the scenarios package offers its own loader (``sim.scenarios.load_scenario``) it is used first.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "sim" / "scenarios"


class WorldSpec(BaseModel):
    scenario: str | None = Field(default=None, description="scenario name or file; None = generated arena")
    seed: int = Field(default=0, description="seed of the scene and the simulated sensors")


class UnknownScenario(LookupError):
    pass


def _scenario_path(name: str) -> Path:
    p = Path(name)
    if p.suffix in (".yaml", ".yml", ".json") and p.exists():
        return p
    for ext in (".yaml", ".yml", ".json"):
        cand = SCENARIO_DIR / f"{name}{ext}"
        if cand.exists():
            return cand
    known = sorted(q.stem for q in SCENARIO_DIR.glob("*.y*ml")) if SCENARIO_DIR.exists() else []
    raise UnknownScenario(f"no scenario {name!r}; known scenarios: {known or 'none yet'} (or pass a file path)")


def load_scene(spec: WorldSpec) -> tuple[Any, tuple[float, float, float]]:
    """(scene, drone_start) of ``spec``."""
    from sim.scene import Scene

    if spec.scenario is None:
        from sim.generators import ARENA_START_XY, generate_arena

        return generate_arena(spec.seed), (float(ARENA_START_XY[0]), float(ARENA_START_XY[1]), 0.0)
    try:
        from sim.scenarios import load_scenario  # type: ignore[attr-defined]
    except ImportError:
        load_scenario = None
    if load_scenario is not None:
        sc = load_scenario(spec.scenario, seed=spec.seed)
        scene = getattr(sc, "scene", sc)
        start = tuple(getattr(sc, "drone_start", (0.0, -1.1, 0.0)))
        return scene, (float(start[0]), float(start[1]), float(start[2]) if len(start) > 2 else 0.0)
    path = _scenario_path(spec.scenario)
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".json":
        data = json.loads(text)
    else:
        import yaml

        data = yaml.safe_load(text)
    if isinstance(data, dict) and "scene" in data:
        scene = Scene.model_validate(data["scene"])
        start = tuple(data.get("drone_start", (0.0, -1.1, 0.0)))
    else:
        scene, start = Scene.model_validate(data), (0.0, -1.1, 0.0)
    return scene, (float(start[0]), float(start[1]), float(start[2]) if len(start) > 2 else 0.0)


def build_context(spec: WorldSpec, *, detector_backend: str = "offline", detector_model_dir: Path | None = None,
                  allow_downloads: bool = False, fly: bool = True) -> Any:
    """A simulated ``ToolContext`` for ``spec``."""
    from tools.context import ToolConfig, ToolContext

    scene, start = load_scene(spec)
    cfg = ToolConfig(detector=detector_backend, allow_download=allow_downloads,
                     **({"grounding_dino_model": str(detector_model_dir)} if detector_model_dir else {}))
    return ToolContext.simulated(scene, seed=spec.seed, drone_start=start, config=cfg, fly=fly)


ContextFactory = Callable[[WorldSpec], Any]
