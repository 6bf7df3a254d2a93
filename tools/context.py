"""``ToolContext``: the shared resources every tool function receives.

One context per drone. It owns the observation source (cameras + motion capture), the detector and planners
(each loaded lazily, once, under a lock, because the server calls tools from worker threads), the drone client,
the arena's obstacle map, the latest observation, the groundings handed out so far and the store of validated
mission plans. Tools never build these themselves, so tests, MCP and REST share one code path.

    ctx = simulated_context(scene, seed=0, drone_start=(-1.0, -1.0, 0.0))  # tools.simulated
    out = observe(ctx, ObserveInput())            # tools.registry for the full list
    png = ctx.view_png("top")                    # what the server attaches as MCP image content
    ctx.close()

The obstacle map (``ctx.obstacle_map``) stands for the arena's surveyed obstacles — the same list the NMPC
avoids — and is used only to validate goals and measure clutter. Detection reads pixels only.
"""

from __future__ import annotations

import itertools
import math
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from control.quadrotor import yaw_of
from drone_link.drone import CommandReply, Drone, FlightResult, LinkEvent, Telemetry
from drone_link.lease import DroneLease, FlightSlot
from drone_link.onboard.geofence import SIDE_MARGIN_M
from drone_link.wire.messages import Mode, StateFlags
from tools.errors import DependencyUnavailable, InvalidRequest, UnknownId
from tools.schemas import DroneState, GroundedCandidate, PlanMissionOutput, TrackedObjectInfo
from world.observation import ObservationSource

ProgressFn = Callable[[float, str], None]
# A leg is reached within this horizontal distance of its goal: the leg monitor's default, and what the scenario
# benchmark judges a target reached by (``tools.navigation.monitor`` exports it to both).
REACH_TOLERANCE_M = 0.25


class ToolConfig(BaseModel):
    """Tunable constants of the tools. Frozen: derive variants with ``model_copy(update=...)``.

    Geofence and failsafe settings are deliberately not reachable through any tool input.
    """

    model_config = ConfigDict(frozen=True)

    detector: str = Field("offline", description="'offline' (sim-trained, bundled) or 'grounding_dino'")
    grounding_dino_model: str = Field("IDEA-Research/grounding-dino-tiny",
                                      description="hub id or local directory of a Grounding DINO checkpoint")
    offline_weights: str | None = Field(None, description="offline detector weights; None = the bundled file")
    allow_download: bool = Field(False, description="allow fetching detector weights from a model hub")
    detection_threshold: float = Field(0.3, ge=0.0, le=1.0, description="box score threshold (the paper: 0.3)")
    text_threshold: float = Field(0.25, ge=0.0, le=1.0, description="Grounding DINO text-token threshold")
    association_radius_m: float = Field(0.5, gt=0.0, description="projected target -> tracked object radius [m]")
    marked_kinds: tuple[str, ...] | None = Field(
        None, description="catalogue categories whose objects carry motion-capture markers at this site, so that "
                          "one present is among the tracked objects; None: the catalogue's tracked kinds (the "
                          "paper's VICON tracks the targets); () where motion capture tracks no objects")
    fpv_range_m: float = Field(3.0, gt=0.0, description="FPV planner range: targets farther go to the top view [m]")
    altitude_m: float = Field(1.0, gt=0.0, description="default flight altitude [m]")
    geofence_margin_m: float = Field(SIDE_MARGIN_M, ge=0.0,
                                     description="goals and paths must be this far inside the arena [m] (the "
                                                 "onboard node's geofence; it refuses paths that leave it)")
    obstacle_inflation_m: float = Field(0.25, ge=0.0, description="drone radius + margin around obstacles [m]")
    standoff_m: float = Field(0.15, ge=0.0, description="extra clearance of a standoff goal beyond inflation [m]")
    reach_tolerance_m: float = Field(REACH_TOLERANCE_M, gt=0.0, description="leg reached: horizontal distance <= this [m]")
    reach_speed_mps: float = Field(0.25, gt=0.0, description="leg reached: speed <= this [m/s]")
    stall_window_s: float = Field(4.0, gt=0.0, description="stalled: less than stall_progress_m in this window [s]")
    stall_progress_m: float = Field(0.05, ge=0.0, description="progress that counts as moving [m]")
    max_replans: int = Field(2, ge=0, description="replans per leg after stalls")
    grid_resolution_m: float = Field(0.05, gt=0.0, description="cell size of the validation occupancy grid [m]")
    top_object_height_m: float = Field(0.0, description="height of the plane the top-view goal pixel is "
                                                        "projected onto (0 = floor) [m]")


@dataclass
class GroundingRecord:
    """A grounded candidate as handed to the agent, plus what it was grounded in."""

    candidate: GroundedCandidate
    view: str
    observation_id: str
    drone_position: tuple[float, float, float]


@dataclass
class StoredPlan:
    """A validated plan. Only these can be executed."""

    plan: PlanMissionOutput
    created: float = field(default_factory=time.time)
    executed: bool = False


class PlanStore:
    """Validated mission plans by id (in memory; the server persists missions in SQLite itself)."""

    def __init__(self) -> None:
        self._plans: dict[str, StoredPlan] = {}
        self._lock = threading.Lock()

    def add(self, plan: PlanMissionOutput) -> str:
        if not plan.accepted:
            raise InvalidRequest("only accepted plans can be stored", "fix the refusal reason and plan again")
        plan_id = "plan-" + uuid.uuid4().hex[:10]
        with self._lock:
            self._plans[plan_id] = StoredPlan(plan.model_copy(update={"plan_id": plan_id}))
        return plan_id

    def get(self, plan_id: str) -> StoredPlan:
        with self._lock:
            if plan_id not in self._plans:
                raise UnknownId(f"no validated plan {plan_id!r}", "call plan_mission and use the plan_id it returns")
            return self._plans[plan_id]

    def __contains__(self, plan_id: str) -> bool:
        return plan_id in self._plans


class ToolContext:
    """Shared resources of the tools. ``tools.simulated.simulated_context`` builds the embedded default.

    Args:
        source: cameras + motion capture (``observe(drone_state, t)``, ``tracked_objects(t)``).
        drone: a :class:`drone_link.drone.Drone` (the link's ``DroneClient``, or a :class:`StandingDrone`).
        arena: the flyable box (``world.scene.Arena``); the geofence is it shrunk by ``geofence_margin_m``.
        obstacle_map: surveyed obstacles as vertical cylinders (cx, cy, r, h) and boxes, see :class:`ObstacleMap`.
        config: :class:`ToolConfig`.
        detector: a ready detector (tests inject one); None = build from config on first use.
        planner_loader: name -> planner; default ``planners.load_planner``.
    """

    def __init__(self, *, source: ObservationSource, drone: Drone, arena: Any, obstacle_map: "ObstacleMap",
                 config: ToolConfig | None = None, detector: Any = None,
                 planner_loader: Callable[[str], Any] | None = None, on_close: Callable[[], None] | None = None,
                 scene: Any = None) -> None:
        self.source = source
        self.drone: Drone = drone
        self.arena = arena
        self.obstacle_map = obstacle_map
        self.config = config or ToolConfig()
        self.scene = scene  # kept for reports/plots only; tools never read object truth from it
        self.missions = PlanStore()
        self.groundings: dict[str, GroundingRecord] = {}
        self.lease = DroneLease()  # who may move the drone; a server's tool runtime gives it the drone's own
        self.sky: Any = None  # a fleet's tools.navigation.sky.Sky that this drone reserves its paths in
        self.home: tuple[float, float, float] | None = None  # a fleet drone's start pad, where it lands when done
        self._detector = detector
        self._planner_loader = planner_loader
        self._planners: dict[str, Any] = {}
        self._load_lock = threading.Lock()
        self._obs_lock = threading.Lock()
        self._observation: Any = None
        self._observation_id: str | None = None
        self._obs_counter = itertools.count(1)
        self._grounding_counter = itertools.count(1)
        self._on_close = on_close
        self.detection_cache: dict[tuple, Any] = {}

    # ---- construction ---------------------------------------------------------------------------------------
    def close(self) -> None:
        if self._on_close is not None:
            self._on_close()
            self._on_close = None

    def __enter__(self) -> "ToolContext":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- lazily loaded heavy parts --------------------------------------------------------------------------
    @property
    def detector(self):
        """The grounding detector (``tools.detection.Detector``), built from config once."""
        if self._detector is None:
            with self._load_lock:
                if self._detector is None:
                    from tools.detection import make_detector
                    self._detector = make_detector(self.config)
        return self._detector

    def planner(self, name: str):
        """Diffusion planner 'topview' or 'fpv', loaded once."""
        if name not in ("topview", "fpv"):
            raise InvalidRequest(f"unknown planner {name!r}", "use 'topview' or 'fpv'")
        if name not in self._planners:
            with self._load_lock:
                if name not in self._planners:
                    loader = self._planner_loader
                    if loader is None:
                        try:
                            from planners import load_planner as loader
                        except ImportError as exc:
                            raise DependencyUnavailable(f"planners.load_planner is not available ({exc})",
                                                        "finish the planners package or inject planner_loader") from exc
                    try:
                        self._planners[name] = loader(name)
                    except (FileNotFoundError, ImportError, OSError) as exc:
                        raise DependencyUnavailable(f"the {name} planner could not be loaded ({exc})",
                                                    "train/export its weights (agentic-diffusion train)") from exc
        return self._planners[name]

    # ---- drone ----------------------------------------------------------------------------------------------
    @property
    def abort_event(self) -> threading.Event:
        """Set: the running flight stops and holds (the lease's stop signal)."""
        return self.lease.abort

    @property
    def execution_lock(self) -> FlightSlot:
        """Held while a tool moves the drone (the lease's flight slot): ``acquire()`` is non-blocking."""
        return self.lease.flight

    def drone_state(self) -> DroneState:
        return to_drone_state(self.drone.state())

    # ---- observations ---------------------------------------------------------------------------------------
    def observe(self, refresh: bool = True):
        """Take (or return the latest) observation; returns (observation_id, Observation)."""
        with self._obs_lock:
            if refresh or self._observation is None:
                state = self.drone.state()
                t = float(to_drone_state(state).t)
                self._observation = self.source.observe(state_vector(state), t)
                self._observation_id = f"obs-{next(self._obs_counter)}"
                self.detection_cache.clear()
            return self._observation_id, self._observation

    @property
    def observation(self):
        """The latest observation, taking one if there is none yet."""
        return self.observe(refresh=False)[1]

    @property
    def observation_id(self) -> str:
        return self.observe(refresh=False)[0]

    def tracked_objects(self, t: float | None = None) -> list[TrackedObjectInfo]:
        t = self.drone_state().t if t is None else t
        return [TrackedObjectInfo(id=str(o.id), category=str(o.category),
                                  position=(float(o.x), float(o.y), float(getattr(o, "z", 0.0))))
                for o in self.source.tracked_objects(t)]

    def image(self, view: str) -> np.ndarray:
        """RGB image (H, W, 3) uint8 of ``view`` in the latest observation."""
        obs = self.observation
        if view == "top":
            return obs.top_rgb
        if view == "fpv":
            return obs.fpv_rgb
        raise InvalidRequest(f"unknown view {view!r}", "use 'top' or 'fpv'")

    def camera(self, view: str):
        obs = self.observation
        return obs.top_camera if view == "top" else obs.fpv_camera

    def view_png(self, view: str) -> bytes:
        """PNG bytes of ``view`` ('top' | 'fpv') of the latest observation (the server's MCP image content)."""
        import cv2

        ok, buf = cv2.imencode(".png", np.ascontiguousarray(self.image(view)[..., ::-1]))
        if not ok:  # pragma: no cover - cv2 only fails on malformed arrays
            raise InvalidRequest(f"could not encode the {view} image")
        return buf.tobytes()

    # ---- groundings -----------------------------------------------------------------------------------------
    def new_grounding_id(self) -> str:
        return f"g{next(self._grounding_counter)}"

    def grounding(self, grounding_id: str) -> GroundingRecord:
        if grounding_id not in self.groundings:
            raise UnknownId(f"no grounding {grounding_id!r}", "call ground (or rank_candidates) and use its ids")
        return self.groundings[grounding_id]


# ---- helpers ------------------------------------------------------------------------------------------------
ON_FLOOR_Z_M = 0.1  # a standing drone lower than this reports itself landed


class StandingDrone:
    """A :class:`drone_link.drone.Drone` that stays where it was put and refuses to fly: for the perception and
    planning tools without a drone link. It is holding already, so ``hold`` and ``abort`` are accepted."""

    def __init__(self, position: tuple[float, float, float], yaw: float = 0.0, drone_id: str = "standing") -> None:
        self.drone_id = drone_id
        self.position = tuple(float(v) for v in position)
        self.yaw = float(yaw)
        self.t = 0.0

    def state(self) -> Telemetry:
        h = self.yaw / 2
        x = np.array([*self.position, 0.0, 0.0, 0.0, math.cos(h), 0.0, 0.0, math.sin(h), 0.0, 0.0, 0.0])
        on_floor = self.position[2] < ON_FLOOR_Z_M
        return Telemetry(t=self.t, x=x, mode=Mode.LANDED if on_floor else Mode.HOVER, seq=0,
                         flags=0 if on_floor else int(StateFlags.AIRBORNE))

    def wait_for(self, pred: Callable[[Telemetry], bool], timeout_s: float, *,
                 sim_timeout_s: float | None = None) -> Telemetry | None:
        st = self.state()  # it never changes: waiting longer would not help
        return st if pred(st) else None

    def fly_path(self, waypoints: np.ndarray, *, timeout_s: float, monitor: Any = None,
                 on_state: Callable[[Telemetry], None] | None = None) -> FlightResult:
        raise DependencyUnavailable("this context has no flying drone (StandingDrone)",
                                    "build the context with tools.simulated.simulated_context(..., fly=True)")

    def command(self, name: str, timeout_s: float = 2.0, *, arg: float | None = None) -> CommandReply:
        mode = self.state().mode
        if name in ("hold", "abort"):
            return CommandReply(accepted=True, reason="standing still", mode=mode)
        return CommandReply(accepted=False, reason=f"{name}: this drone has no flight link", mode=mode)

    def subscribe_events(self, cb: Callable[[LinkEvent], None]) -> Callable[[], None]:
        return lambda: None  # nothing ever happens to it

    def close(self) -> None:
        pass


def to_drone_state(s: Telemetry | None) -> DroneState:
    """What the tools report of the link's :class:`drone_link.drone.Telemetry` (t, x (13,) = [p, v,
    q(w,x,y,z), ω], mode, flags): position, velocity, yaw, speed, the mode's label and whether the state is fresh."""
    if s is None:
        raise DependencyUnavailable("the drone has not reported a state yet", "wait for the link to connect")
    x = np.asarray(s.x, float)
    if x.shape[-1] < 10:
        raise InvalidRequest(f"drone state vector has {x.shape[-1]} entries, expected 13")
    p, v, q = x[:3], x[3:6], x[6:10]
    return DroneState(t=float(s.t), position=tuple(map(float, p)), velocity=tuple(map(float, v)), yaw=yaw_of(q[:4]),
                      speed=float(np.linalg.norm(v)), mode=s.mode.label, link_ok=not s.state_stale)


def state_vector(s: Telemetry) -> np.ndarray:
    """What ``SimWorld.observe`` takes: the (13,) state."""
    return np.asarray(s.x, float)


class ObstacleMap:
    """The arena's surveyed obstacle geometry (walls + obstacle footprints and heights, no names): the same
    obstacle list the NMPC avoids. Used only to validate goals (inside obstacles -> standoff), check
    reachability on an occupancy grid and measure clutter; never to detect or name targets.

    Built from a scene by :meth:`from_scene`, which strips categories so nothing downstream can read labels.
    """

    def __init__(self, scene: Any) -> None:
        self._scene = scene
        self._derived: dict[tuple, Any] = {}  # see cached()
        self._cylinder_groups: list[list[tuple[float, float, float, float]]] | None = None

    @classmethod
    def from_scene(cls, scene: Any) -> "ObstacleMap":
        anon = [o.model_copy(update={"id": f"obstacle_{i}", "category": "obstacle", "aliases": ()})
                for i, o in enumerate(scene.objects) if o.obstacle]
        return cls(scene.model_copy(update={"objects": tuple(anon)}))

    @property
    def arena(self):
        return self._scene.arena

    @property
    def surveyed_scene(self):
        """The scene this map stands on, anonymised (arena, walls, obstacle geometry; no names): what a flight
        record keeps so a replay plans around the same obstacles."""
        return self._scene

    def cylinder_groups(self) -> list[list[tuple[float, float, float, float]]]:
        """Obstacles as the onboard NMPC models them, per obstacle: the vertical cylinders (cx, cy, r, h) [m]
        covering it (one for a compact object, a row of them along a long one). Computed once: goal checks call
        this for thousands of candidate points."""
        if self._cylinder_groups is None:
            self._cylinder_groups = self._scene.obstacle_cylinder_groups()
        return self._cylinder_groups

    def cached(self, key: tuple, build: Callable[[], Any]) -> Any:
        """``build()`` computed once per ``key`` and kept: a value derived from this map alone (grids, masks on
        them), which never changes because the map does not."""
        if key not in self._derived:
            self._derived[key] = build()
        return self._derived[key]

    def grid(self, z_flight: float, inflate_m: float, resolution_m: float = 0.05, *, beyond_m: float = 0.0):
        """``world.occupancy.OccupancyGrid`` at ``z_flight`` (cached). ``beyond_m`` > 0 grows the grid past the
        arena by that much, so the arena's edge stops counting as an obstacle (clearance to obstacles only)."""
        from world.occupancy import occupancy_grid

        def build():
            a = self._scene.arena
            bounds = None if beyond_m <= 0 else (a.xmin - beyond_m, a.xmax + beyond_m, a.ymin - beyond_m,
                                                 a.ymax + beyond_m)
            return occupancy_grid(self._scene, z_flight=z_flight, inflate_m=inflate_m, resolution_m=resolution_m,
                                  bounds=bounds)
        key = ("grid", round(z_flight, 3), round(inflate_m, 3), round(resolution_m, 3), round(beyond_m, 3))
        return self.cached(key, build)

    def footprint_distances(self, xy) -> np.ndarray:
        """(N, M) horizontal distance [m] from world points (N, 2) to each obstacle footprint, low ones included
        (0 inside): which obstacle a point stands at."""
        from world.occupancy import footprint_distance

        pts = np.atleast_2d(np.asarray(xy, float))
        objs = [o for o in self._scene.objects if o.obstacle]
        if not objs:
            return np.zeros((len(pts), 0))
        return np.stack([np.maximum(footprint_distance(o, pts), 0.0) for o in objs], 1)

    def clearance(self, xy: np.ndarray, z_flight: float) -> np.ndarray:
        """(N,) distance [m, >= 0] from world points (N, 2) to the nearest flight-band obstacle or the arena edge."""
        from world.occupancy import clearance_at

        return clearance_at(self._scene, np.atleast_2d(np.asarray(xy, float)), z_flight=z_flight)

    def obstacle_footprints(self, z_low: float = 0.0, z_high: float = 10.0):
        """Obstacle objects (anonymous) reaching into [z_low, z_high], for clutter measures."""
        return [o for o in self._scene.objects if o.top >= z_low and o.z0 <= z_high]

    def blocks_sight(self, eye, point, *, step_m: float = 0.02, spare_m: float = 0.0) -> bool:
        """Whether a known obstacle stands between the 3-D points ``eye`` and ``point`` (the segment enters an
        obstacle's footprint below its top): whether a camera at ``eye`` could see ``point``. The last
        ``spare_m`` of the segment is not tested (``point`` inside an object: its own body)."""
        a, b = np.asarray(eye, float), np.asarray(point, float)
        length = float(np.linalg.norm(b - a))
        n = max(2, int(length / step_m))
        end = max(0.0, 1.0 - spare_m / max(length, 1e-9))
        seg = a + (b - a) * np.linspace(0.0, end, n)[:-1, None]  # the point itself may touch a surface
        for o in self._scene.objects:
            if o.obstacle and bool((o.contains_xy(seg[:, :2]) & (seg[:, 2] >= o.z0) & (seg[:, 2] <= o.top)).any()):
                return True
        return False

    def scene_for_planning(self):
        """The anonymous obstacle scene (for occupancy / A* fallbacks)."""
        return self._scene
