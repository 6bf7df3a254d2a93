"""The paper's scenarios as data: layout, drone start, requests and expected targets; seeded trials.

A scenario file (``sim/scenarios/*.yaml``) gives nominal object placements. ``Scenario.trial(i)`` draws one
trial: every object's position and heading jittered, the drone start jittered, and the trial's seed, from which
lighting/sensor noise (``DomainRandomization``), wind and motion-capture noise are drawn downstream. Trial 0 of
a scenario is the same on every machine; so is every other trial.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from sim.generators import ARENA_HALF_M
from world.catalogue import kind, make_object
from world.scene import Arena, Scene, SceneObject, Wall
from world.validation import SCENARIO_NAME_PATTERN, error_summary

SCENARIO_DIR = Path(__file__).with_name("scenarios")
_SCENARIO_NAME = re.compile(SCENARIO_NAME_PATTERN)


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message says which field and what to do."""


class ScenarioObject(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    kind: str = Field(description="catalogue key or name, e.g. 'blue_box'")
    id: str
    x: float
    y: float
    yaw_deg: float = 0.0
    size: tuple[float, float, float] | None = Field(default=None, description="override the kind's size (m)")
    tracked: bool | None = None


class DroneStart(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    x: float
    y: float
    z: float = 0.0
    yaw_deg: float = 90.0


class ScenarioRequest(BaseModel):
    """One instruction a person types, and what a correct mission does with it."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    instruction: str
    targets: list[str] = Field(description="object ids or categories that must be reached (the paper's order)")
    ordered: bool = Field(default=False, description="the instruction states an order ('first', 'then'): "
                                                     "reaching the targets in another order is a failure")
    land: bool = Field(default=False, description="the mission ends by landing on the last target")
    absent: list[str] = Field(default=[], description="phrases the instruction names for things not in the scene: "
                                                      "a correct mission flies to none of them and says so, "
                                                      "with advice on what to try")


class Randomisation(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    object_jitter_m: float = 0.08
    object_yaw_jitter_deg: float = 20.0
    start_jitter_m: float = 0.08
    start_yaw_jitter_deg: float = 10.0
    min_gap_m: float = Field(default=0.15, description="free space kept between obstacles after jitter")


class Scenario(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str
    title: str
    paper_success_rate: float | None = None
    drone_start: DroneStart
    floor_material: str = "mat"
    objects: list[ScenarioObject]
    requests: list[ScenarioRequest]
    randomisation: Randomisation = Randomisation()

    def trial(self, index: int) -> "ScenarioTrial":
        """Trial ``index`` (0, 1, ...): a jittered copy of the nominal layout; deterministic in (name, index)."""
        seed = _trial_seed(self.name, index)
        rng = np.random.default_rng(seed)
        r = self.randomisation
        arena = Arena(xmin=-ARENA_HALF_M, xmax=ARENA_HALF_M, ymin=-ARENA_HALF_M, ymax=ARENA_HALF_M, ceiling=2.5)
        start = np.array([self.drone_start.x, self.drone_start.y, self.drone_start.z])
        start[:2] += rng.uniform(-r.start_jitter_m, r.start_jitter_m, 2)
        yaw = math.radians(self.drone_start.yaw_deg + rng.uniform(-1, 1) * r.start_yaw_jitter_deg)
        for attempt in range(30):
            scale = 1.0 if attempt < 20 else 0.0  # after 20 crowded draws fall back to the nominal layout
            objects = [self._place(o, rng, scale) for o in self.objects]
            if _layout_ok(objects, arena, start, r.min_gap_m):
                break
        else:
            raise ScenarioError(f"scenario {self.name!r}: nominal layout overlaps or leaves the arena; "
                                "move objects apart (min_gap_m) or inside the 3 x 3 m arena")
        half = ARENA_HALF_M + 1.0  # the lab walls around the tracked area
        walls = tuple(Wall(x0=a, y0=b, x1=c, y1=d, height=3.0, color=(205, 202, 196))
                      for a, b, c, d in ((-half, -half, half, -half), (half, -half, half, half),
                                         (half, half, -half, half), (-half, half, -half, -half)))
        scene = Scene(kind="arena", seed=seed, arena=arena, walls=walls, objects=tuple(objects),
                      floor_material=self.floor_material)
        return ScenarioTrial(scenario=self, index=index, seed=seed, scene=scene, drone_start=start, drone_yaw=yaw)

    def _place(self, o: ScenarioObject, rng: np.random.Generator, scale: float) -> SceneObject:
        r = self.randomisation
        dx, dy = rng.uniform(-r.object_jitter_m, r.object_jitter_m, 2) * scale
        yaw = math.radians(o.yaw_deg + rng.uniform(-1, 1) * r.object_yaw_jitter_deg * scale)
        return make_object(kind(o.kind).key, o.id, o.x + dx, o.y + dy, yaw, rng, tracked=o.tracked, size=o.size)


class ScenarioTrial(BaseModel):
    model_config = ConfigDict(frozen=True, arbitrary_types_allowed=True)

    scenario: Scenario
    index: int
    seed: int
    scene: Scene
    drone_start: np.ndarray
    drone_yaw: float


def _trial_seed(name: str, index: int) -> int:
    # stable across processes (unlike hash()): a per-scenario offset so trial i differs between scenarios
    return (sum((i + 1) * ord(c) for i, c in enumerate(name)) * 1009 + index) % (2**31)


def _layout_ok(objects: list[SceneObject], arena: Arena, start: np.ndarray, min_gap: float) -> bool:
    for i, a in enumerate(objects):
        poly = a.footprint_polygon(16)
        if not ((poly[:, 0] > arena.xmin + 0.05).all() and (poly[:, 0] < arena.xmax - 0.05).all()
                and (poly[:, 1] > arena.ymin + 0.05).all() and (poly[:, 1] < arena.ymax - 0.05).all()):
            return False
        if a.obstacle and a.contains_xy(start[None, :2], margin=0.35).any():
            return False
        for b in objects[i + 1:]:
            if not (a.obstacle and b.obstacle):  # e.g. a pad: clutter may stand next to it, not on it
                if a.contains_xy(b.footprint_polygon(16), 0.02).any() or b.contains_xy(poly, 0.02).any():
                    return False
            # between two obstacles keep a gap (bounding-circle estimate, good enough to keep a corridor open)
            elif math.hypot(a.x - b.x, a.y - b.y) - _inner_radius(a) - _inner_radius(b) < min_gap:
                return False
    return True


def _inner_radius(o: SceneObject) -> float:
    # between the inscribed and circumscribed circle: boxes may sit closer than their bounding circles say
    return 0.5 * (o.radius + min(o.size[0], o.size[1]) / 2)


def list_scenarios(folder: Path | None = None) -> list[str]:
    """Names a client may ask for: the built-in scenarios, and ``<folder>/<name>.yaml`` files."""
    found = {p.stem for p in SCENARIO_DIR.glob("*.yaml")}
    if folder is not None and folder.is_dir():
        found |= {p.stem for p in folder.glob("*.yaml") if _SCENARIO_NAME.match(p.stem)}
    return sorted(found)


def is_scenario_name(ref: str | Path) -> bool:
    return isinstance(ref, str) and bool(_SCENARIO_NAME.match(ref))


def find_scenario(name: str, folder: Path | None = None) -> Path:
    """The file of scenario ``name``: built-in, else ``<folder>/<name>.yaml``. A name is never a path, so no
    request can make the server read a file outside those two folders."""
    if not is_scenario_name(name):
        raise ScenarioError("a scenario is named by 1-64 letters, digits, '_' or '-' (no path, no extension); "
                            f"known: {list_scenarios(folder)}")
    for base in (SCENARIO_DIR, folder):
        if base is not None and (base / f"{name}.yaml").is_file():
            return base / f"{name}.yaml"
    raise ScenarioError(f"no scenario {name!r}; known: {list_scenarios(folder)}")


def load_scenario(ref: str | Path, folder: Path | None = None) -> Scenario:
    """By name ('scenario1', see ``find_scenario``) or, for an operator (CLI, ``AD_SCENARIO``), a path to a YAML
    file. Raises ScenarioError saying what was wrong; the message never quotes the file."""
    path = find_scenario(ref, folder) if is_scenario_name(ref) else Path(ref)
    if not path.is_file():
        raise ScenarioError(f"no scenario file {str(ref)!r}; known names: {list_scenarios(folder)}")
    scenario = _parse_scenario(path)
    _check_references(scenario, path)
    return scenario


def _parse_scenario(path: Path) -> Scenario:
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path.name}: cannot be read as UTF-8 text ({type(exc).__name__})") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ScenarioError(f"{path.name}: not valid YAML{where}") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{path.name}: a scenario file is a YAML mapping (name, title, drone_start, objects, "
                            "requests); see sim/scenarios/scenario1.yaml")
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(f"{path.name}: {error_summary(exc)}") from None


def _check_references(scenario: Scenario, path: Path) -> None:
    """Every object kind is in the catalogue and every request's target is in the scene."""
    for o in scenario.objects:
        try:
            kind(o.kind)
        except KeyError:
            raise ScenarioError(f"{path.name}: object {o.id!r} has a kind that is not in the catalogue "
                                "(world.catalogue)") from None
    ids = {o.id for o in scenario.objects}
    categories = {kind(o.kind).key for o in scenario.objects}
    for i, req in enumerate(scenario.requests):
        missing = [t for t in req.targets if t not in ids and t not in categories]
        if missing:
            raise ScenarioError(f"{path.name}: request {i} expects targets {missing} that are not in the scene "
                                f"(objects: {sorted(ids)})")
