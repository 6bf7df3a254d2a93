"""Procedural scenarios: random arena layouts and random requests, judged like the paper's four.

``random_scenario(seed, index)`` draws one :class:`sim.scenario.Scenario` (one request, no jitter: the layout
is random already) and the categories the benchmark reports it under. Everything comes from data: the object
kinds, names and aliases from ``world.catalogue``; the arena and top-view sizes from ``sim.generators`` and
``world.camera``; the wording templates and colour synonyms below. The same (seed, index) gives the same
scenario on every machine.

Layout: the requested targets (one may stand outside the top camera's 2 x 2 m coverage), two to four pieces of
clutter (tall shelves and plants among them), sometimes an unrequested target kind or a rug as a distractor,
landing pads for landing requests, and the drone's start on a random side of the arena facing inwards.
Objects keep ``MIN_GAP_M`` between them (so the drone can pass) and clear of the start.

Wording kinds (one per request): ``name`` (display names), ``alias`` (the catalogue's aliases, never one that is
a word of another kind in the scene), ``colour`` (a colour synonym for a kind named by its colour: "the navy
crate"), ``ordered`` (order words: the order is judged), ``nearest_to`` (two of a kind, the one nearest a
reference, with a clear margin), ``landing`` (the clearest of two pads, alone or after other targets) and
``absent`` (a kind that is not in the scene, alone or beside present ones: the correct outcome is to fly to none
of it and say so with advice). Target kinds (per requested object): ``small``, ``tall`` (>= ``TALL_M``),
``flat`` (pads), ``outside_top`` (outside the top view's coverage).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.generators import ARENA_HALF_M
from sim.scenario import DroneStart, Randomisation, Scenario, ScenarioError, ScenarioObject, ScenarioRequest, _layout_ok
from world.camera import ARENA_TOP_COVERAGE_M
from world.catalogue import CATALOGUE, DISTRACTORS, PAPER_TARGETS, make_object, resolve_name
from world.scene import Arena, SceneObject

TALL_M = 0.9                      # a target at least this tall stands through the flight band
MIN_GAP_M = 0.35                  # free space between obstacles: the drone (inflated 0.25 m) can pass most gaps
TOP_HALF_M = ARENA_TOP_COVERAGE_M / 2
PLACE_LIMIT_M = ARENA_HALF_M - 0.2
NEAREST_MARGIN_M = 0.5            # "nearest to": the far instance is at least this much farther from the reference
CLEAR_PAD_GAP_M = 0.45            # the clear pad has no obstacle this close to its edge
CROWD_GAP_M = 0.3                 # the crowded pad has two or more obstacles this close to its edge
REQUESTABLE = tuple(k for k in PAPER_TARGETS if k != "landing_site")
WORDINGS = ("name", "alias", "colour", "ordered", "nearest_to", "landing", "absent")
WORDING_WEIGHTS = (0.18, 0.2, 0.1, 0.16, 0.1, 0.12, 0.14)
TARGET_KINDS = ("small", "tall", "flat", "outside_top")

# The generator's own colour vocabulary (deliberately not the detector's table): a person's words for colours
COLOUR_SYNONYMS = {"blue": ("navy", "azure", "cobalt", "dark blue"), "black": ("charcoal", "jet black", "ebony"),
                   "red": ("crimson", "scarlet", "bright red")}
# kinds a person names by their colour: (the colour, nouns for the thing)
COLOUR_NAMED = {"blue_box": ("blue", ("box", "crate", "cube")), "black_box": ("black", ("box", "crate", "cube")),
                "fire_extinguisher": ("red", ("extinguisher", "cylinder"))}
LEADS = ("find", "go to", "fly to", "visit", "locate", "search for", "can you find", "please go to",
         "navigate to", "head to")
ORDER_TEMPLATES = (("first {}", "then {}", "and finally {}"), ("{} first", "then {}", "then {}"),
                   ("start with {}", "next {}", "and after that {}"))
NEAREST_TEMPLATES = ("find the {t} nearest to the {r}", "go to the {t} closest to the {r}",
                     "fly to the {t} that is nearest the {r}")
LANDING_TEMPLATES = ("find the cleanest landing site for the drone", "land on the clearest landing pad",
                     "pick the least cluttered pad and land on it")
THEN_LAND_TEMPLATES = ("{lead} {targets}, then land on the clearest landing pad",
                       "{lead} {targets} and then land on the least cluttered pad")


@dataclass(frozen=True)
class IntendedParse:
    """What the request says, as the generator wrote it: what a correct reading of its text gives (the offline
    agent's parser is measured against it, ``bench wording``). ``targets``: the target phrases in the order they
    are to be visited (absent ones included), without articles; ``kinds``: the catalogue kind each one names;
    ``task``: 'navigate' | 'landing_site' |
    'nearest_to'; ``then_land``: a landing on the clearest pad after the targets."""

    task: str
    targets: tuple[str, ...]
    kinds: tuple[str, ...]
    ordered: bool = False
    then_land: bool = False
    reference: str | None = None


@dataclass(frozen=True)
class RandomScenario:
    """One generated scenario, the categories it counts under, and what its request means."""

    scenario: Scenario
    wording: str
    target_kinds: tuple[str, ...]
    intended: IntendedParse


def random_scenarios(count: int, seed: int = 0) -> list[RandomScenario]:
    return [random_scenario(seed, i) for i in range(count)]


def random_scenario(seed: int, index: int, wording: str | None = None) -> RandomScenario:
    """Scenario ``index`` of the family ``seed`` (``wording``: force that wording kind instead of drawing one);
    layouts that cannot be completed are redrawn."""
    rng = np.random.default_rng([seed, index])
    for _ in range(40):
        kind = str(rng.choice(WORDINGS, p=WORDING_WEIGHTS))
        drawn = _Draw(rng, f"random_s{seed}_{index:04d}").build(wording or kind)
        if drawn is not None:
            return drawn
    raise ScenarioError(f"random scenario {seed}/{index}: no valid layout in 40 draws")


class _Draw:
    """One attempt at a scenario: objects are added one at a time, each kept only if the layout stays valid."""

    def __init__(self, rng: np.random.Generator, name: str) -> None:
        self.rng, self.name = rng, name
        self.arena = Arena(xmin=-ARENA_HALF_M, xmax=ARENA_HALF_M, ymin=-ARENA_HALF_M, ymax=ARENA_HALF_M, ceiling=2.5)
        self.start = self._start()
        self.placed: list[tuple[ScenarioObject, SceneObject]] = []
        self.keep_clear: list[SceneObject] = []  # the clear landing pad: no obstacle within CLEAR_PAD_GAP_M of it

    # ---- layout ------------------------------------------------------------------------------------------
    def _start(self) -> DroneStart:
        side = int(self.rng.integers(4))  # 0: south edge facing north, then counter-clockwise
        along, depth = float(self.rng.uniform(-0.7, 0.7)), float(self.rng.uniform(1.0, 1.2))
        x, y = [(along, -depth), (depth, along), (-along, depth), (-depth, -along)][side]
        facing = 90.0 + 90.0 * side + float(self.rng.uniform(-25, 25))
        return DroneStart(x=round(x, 3), y=round(y, 3), yaw_deg=round(facing, 1))

    def _count(self, key: str) -> int:
        return sum(o.kind == key for o, _ in self.placed)

    def add(self, key: str, where: str = "anywhere", near: tuple[float, float, float, float] | None = None
            ) -> SceneObject | None:
        """Place one ``key`` object: ``where`` 'anywhere' | 'inside_top' | 'outside_top'; ``near``: (x, y, r_min,
        r_max) rings around a point. None when 30 tries all overlap."""
        k = CATALOGUE[key]
        oid = f"{key}_{self._count(key)}"
        for _ in range(30):
            if near is not None:
                ang, r = self.rng.uniform(0, 2 * math.pi), self.rng.uniform(near[2], near[3])
                x, y = near[0] + r * math.cos(ang), near[1] + r * math.sin(ang)
            elif where == "outside_top":
                a, b = self.rng.uniform(TOP_HALF_M + 0.12, PLACE_LIMIT_M), self.rng.uniform(-0.9, 0.9)
                x, y = [(a, b), (-a, b), (b, a), (b, -a)][int(self.rng.integers(4))]
            else:
                lim = TOP_HALF_M - 0.15 if where == "inside_top" else PLACE_LIMIT_M
                x, y = self.rng.uniform(-lim, lim, 2)
            size = tuple(round(float(v), 3) for v in np.array(k.size_min) + (np.array(k.size_max)
                                                                               - np.array(k.size_min)) * self.rng.random(3))
            if k.shape.value == "cylinder":
                size = (size[0], size[0], size[2])
            spec = ScenarioObject(kind=key, id=oid, x=round(float(x), 3), y=round(float(y), 3),
                                  yaw_deg=round(float(self.rng.uniform(-90, 90)), 1), size=size)
            obj = make_object(key, oid, spec.x, spec.y, math.radians(spec.yaw_deg), self.rng, size=size)
            start = np.array([self.start.x, self.start.y])
            if obj.obstacle and any(_edge_gap(p, obj) < CLEAR_PAD_GAP_M for p in self.keep_clear):
                continue
            if _layout_ok([o for _, o in self.placed] + [obj], self.arena, start, MIN_GAP_M):
                self.placed.append((spec, obj))
                return obj
        return None

    # ---- requests ----------------------------------------------------------------------------------------
    def build(self, wording: str) -> RandomScenario | None:
        request = getattr(self, f"_request_{wording}")()
        if request is None:
            return None
        for key in self.rng.permutation(list(DISTRACTORS))[:int(self.rng.integers(2, 5))]:
            self.add(str(key))  # clutter that does not fit is left out
        if self.rng.random() < 0.25:
            self.add("rug")
        requested = set(request.targets)
        said = set(request.text.split())  # an unrequested kind must not answer to a word of the request
        spare = [k for k in REQUESTABLE if not self._count(k) and k not in request.absent_keys
                 and not said & {w for n in CATALOGUE[k].names() for w in n.split()}]
        if spare and self.rng.random() < 0.4:  # an unrequested target kind: a distractor a detector knows
            self.add(str(self.rng.choice(spare)))
        scenario = Scenario(name=self.name, title=f"random ({wording})", drone_start=self.start,
                            floor_material=str(self.rng.choice(["mat", "concrete", "tiles"])),
                            objects=[o for o, _ in self.placed],
                            requests=[ScenarioRequest(instruction=request.text, targets=request.targets,
                                                      ordered=request.ordered, land=request.land,
                                                      absent=request.absent)],
                            randomisation=Randomisation(object_jitter_m=0.0, object_yaw_jitter_deg=0.0,
                                                        start_jitter_m=0.0, min_gap_m=MIN_GAP_M))
        objects = self._objects(requested)
        kinds = sorted({self._target_kind(o) for o in objects} | {"outside_top" for o in objects if self._outside_top(o)})
        return RandomScenario(scenario=scenario, wording=wording, target_kinds=tuple(kinds),
                              intended=request.intended())

    def _objects(self, targets: set[str]) -> list[SceneObject]:
        return [o for _, o in self.placed if o.id in targets or o.category in targets]

    @staticmethod
    def _target_kind(o: SceneObject) -> str:
        if not o.obstacle:
            return "flat"
        return "tall" if o.height >= TALL_M else "small"

    @staticmethod
    def _outside_top(o: SceneObject) -> bool:
        return max(abs(o.x), abs(o.y)) > TOP_HALF_M

    def _place_targets(self, keys: list[str]) -> bool:
        """One object per key; with probability 0.3 one of them outside the top view's coverage, the others
        inside it (clutter goes anywhere)."""
        outside = int(self.rng.integers(len(keys))) if keys and self.rng.random() < 0.3 else -1
        return all(self.add(k, "outside_top" if i == outside else "inside_top") is not None
                   for i, k in enumerate(keys))

    def _pick(self, n: int, pool=REQUESTABLE) -> list[str]:
        return [str(k) for k in self.rng.choice(list(pool), size=n, replace=False)]

    def _phrase(self, key: str, style: str) -> str:
        k = CATALOGUE[key]
        if style == "alias":
            others = {c for _, o in self.placed for c in (o.category,) if c != key}
            words = {w for c in others for n in CATALOGUE[c].names() for w in n.split()}
            usable = [a for a in k.aliases if resolve_name(a) == key and not set(a.split()) & words]
            if usable:
                return "the " + str(self.rng.choice(usable)).removeprefix("the ")
        return "the " + k.display_name

    def _lead(self) -> str:
        return str(self.rng.choice(LEADS))

    @staticmethod
    def _join(parts: list[str]) -> str:
        return parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]

    def _plain(self, style: str) -> "_Request | None":
        keys = self._pick(int(self.rng.integers(1, 5)))
        if not self._place_targets(keys):
            return None
        lead = self._lead()
        phrases = [self._phrase(k, style) for k in keys]
        return _Request(text=f"{lead} {self._join(phrases)}", targets=keys, phrases=phrases, kinds=keys)

    def _request_name(self) -> "_Request | None":
        return self._plain("name")

    def _request_alias(self) -> "_Request | None":
        return self._plain("alias")

    def _request_colour(self) -> "_Request | None":
        keys = self._pick(int(self.rng.integers(1, 3)), tuple(COLOUR_NAMED))
        # a same-shaped box of another colour makes the colour word matter
        if not self._place_targets(keys) or self.add(str(self.rng.choice(["red_box", "green_box", "white_box"]))) \
                is None:
            return None
        phrases = []
        for k in keys:
            colour, nouns = COLOUR_NAMED[k]
            phrases.append(f"the {self.rng.choice(COLOUR_SYNONYMS[colour])} {self.rng.choice(nouns)}")
        return _Request(text=f"{self._lead()} {self._join(phrases)}", targets=keys, phrases=phrases, kinds=keys)

    def _request_ordered(self) -> "_Request | None":
        keys = self._pick(int(self.rng.integers(2, 4)))
        if not self._place_targets(keys):
            return None
        template = ORDER_TEMPLATES[int(self.rng.integers(len(ORDER_TEMPLATES)))]
        phrases = [self._phrase(k, str(self.rng.choice(["name", "alias"]))) for k in keys]
        parts = [template[0].format(phrases[0])] + [template[min(i, 2)].format(p) for i, p in enumerate(phrases[1:], 1)]
        lead = f"{self._lead()} " if template[0].startswith("{") else ""
        return _Request(text=lead + ", ".join(parts), targets=keys, ordered=True, phrases=phrases, kinds=keys)

    def _request_nearest_to(self) -> "_Request | None":
        key, ref = self._pick(2)
        ref_obj = self.add(ref, "inside_top")
        near = ref_obj and self.add(key, near=(ref_obj.x, ref_obj.y, 0.45, 0.8))
        if not near:
            return None
        for _ in range(5):  # the other instance anywhere, but clearly farther from the reference
            far = self.add(key, "inside_top")
            if far is None:
                return None
            if math.dist((far.x, far.y), (ref_obj.x, ref_obj.y)) \
                    >= math.dist((near.x, near.y), (ref_obj.x, ref_obj.y)) + NEAREST_MARGIN_M:
                break
            self.placed.pop()
        else:
            return None
        t, r = CATALOGUE[key].display_name, CATALOGUE[ref].display_name
        text = str(self.rng.choice(NEAREST_TEMPLATES)).format(t=t, r=r)
        return _Request(text=text, targets=[near.id], task="nearest_to", phrases=[t], reference=r,
                        kinds=[key])

    def _request_landing(self) -> "_Request | None":
        keys = self._pick(int(self.rng.integers(0, 3)))
        clear = self.add("landing_site", "inside_top")
        crowded = clear and self.add("landing_site", "inside_top")
        if not crowded or any(_edge_gap(clear, o) < CLEAR_PAD_GAP_M for _, o in self.placed if o.obstacle):
            return None
        self.keep_clear.append(clear)
        half = crowded.size[0] / 2
        for key in ("bin", "chair", "plant", "red_box"):  # crowd the other pad on several sides
            self.add(key, near=(crowded.x, crowded.y, half + 0.2, half + 0.35))
        if sum(_edge_gap(crowded, o) < CROWD_GAP_M for _, o in self.placed if o.obstacle) < 2 \
                or not self._place_targets(keys):
            return None
        if keys:
            phrases = [self._phrase(k, str(self.rng.choice(["name", "alias"]))) for k in keys]
            text = str(self.rng.choice(THEN_LAND_TEMPLATES)).format(lead=self._lead(), targets=self._join(phrases))
            return _Request(text=text, targets=keys + [clear.id], land=True, phrases=phrases, then_land=True,
                            kinds=keys)
        text = str(self.rng.choice(LANDING_TEMPLATES))
        return _Request(text=text, targets=[clear.id], land=True, task="landing_site", phrases=["landing site"],
                        kinds=["landing_site"])

    def _request_absent(self) -> "_Request | None":
        present = self._pick(int(self.rng.integers(0, 3)))
        missing = [k for k in self._pick(len(present) + 1) if k not in present][:1]
        if not self._place_targets(present):
            return None
        keys = present + missing
        order = [keys[i] for i in self.rng.permutation(len(keys))]
        lead = self._lead()
        phrases = [self._phrase(k, 'name') for k in order]
        return _Request(text=f"{lead} {self._join(phrases)}", targets=present,
                        absent=[CATALOGUE[k].display_name for k in missing], absent_keys=tuple(missing),
                        phrases=phrases, kinds=order)


@dataclass
class _Request:
    text: str
    targets: list[str]
    ordered: bool = False
    land: bool = False
    absent: list[str] | None = None
    absent_keys: tuple[str, ...] = ()
    phrases: list[str] | None = None  # the target phrases as written, in visiting order
    kinds: list[str] | None = None    # the catalogue kind of each phrase
    task: str = "navigate"
    then_land: bool = False
    reference: str | None = None

    def __post_init__(self) -> None:
        self.absent = list(self.absent or [])

    def intended(self) -> IntendedParse:
        return IntendedParse(task=self.task, targets=tuple(p.removeprefix("the ") for p in self.phrases or []),
                             kinds=tuple(self.kinds or []), ordered=self.ordered, then_land=self.then_land, reference=self.reference)


def _edge_gap(pad: SceneObject, other: SceneObject) -> float:
    """Gap between a (square) pad's edge and ``other``'s bounding circle: centre distance less the pad's
    half side and the other's radius (an estimate, exact along the pad's axes); inf for the pad itself."""
    if other.id == pad.id:
        return math.inf
    return math.hypot(pad.x - other.x, pad.y - other.y) - pad.size[0] / 2 - other.radius
