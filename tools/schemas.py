"""Inputs and outputs of every agent tool (pydantic v2).

These models are the tools' public contract: the MCP server and the REST routes derive their JSON schemas from
them, and the ``Field(description=...)`` texts are what the LLM reads. Conventions (DESIGN.md): SI units, world
ENU z-up with the origin at the arena centre on the floor, pixels as (row, col), yaw in radians about +z.

Tool chain: observe -> select_views -> [look_towards -> select_views] -> ground -> [rank_candidates] ->
plan_mission -> plan_trajectory -> execute_mission; plus get_drone_state and abort_mission.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from world.validation import FINITE, Identifier, Metres, Phrase, Seed, Text

View = Literal["top", "fpv"]
PlannerName = Literal["topview", "fpv"]
Vec3 = tuple[float, float, float]
Pixel = tuple[float, float]
WorldPoint = tuple[Metres, Metres, Metres]  # what a client may send: finite and within a kilometre

PLANNER_OF_VIEW: dict[str, str] = {"top": "topview", "fpv": "fpv"}


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _Input(_Model):
    """A tool's arguments: what an LLM or any MCP client sends (world.validation's rules)."""

    model_config = FINITE


# ---- shared pieces ------------------------------------------------------------------------------------------
class PixelBox(_Model):
    """An axis-aligned image box in pixels, (row, col) convention, inclusive-exclusive like array slices."""

    row_min: float = Field(description="top edge [px]")
    col_min: float = Field(description="left edge [px]")
    row_max: float = Field(description="bottom edge [px]")
    col_max: float = Field(description="right edge [px]")

    @property
    def center(self) -> Pixel:
        return (0.5 * (self.row_min + self.row_max), 0.5 * (self.col_min + self.col_max))

    @property
    def area(self) -> float:
        return max(0.0, self.row_max - self.row_min) * max(0.0, self.col_max - self.col_min)

    def iou(self, other: "PixelBox") -> float:
        r0, c0 = max(self.row_min, other.row_min), max(self.col_min, other.col_min)
        r1, c1 = min(self.row_max, other.row_max), min(self.col_max, other.col_max)
        inter = max(0.0, r1 - r0) * max(0.0, c1 - c0)
        union = self.area + other.area - inter
        return inter / union if union > 0 else 0.0


class DroneState(_Model):
    """The drone as motion capture / the onboard node reports it."""

    t: float = Field(description="time of the state [s] on the mission clock")
    position: Vec3 = Field(description="world position (x, y, z) [m]")
    velocity: Vec3 = Field(default=(0.0, 0.0, 0.0), description="world velocity (vx, vy, vz) [m/s]")
    yaw: float = Field(default=0.0, description="heading about +z [rad], 0 = facing world +x")
    speed: float = Field(default=0.0, description="norm of the velocity [m/s]")
    mode: str = Field(default="unknown", description="onboard mode, e.g. 'idle', 'hover', 'tracking', 'landed', 'failsafe'")
    link_ok: bool = Field(default=True, description="False when the ground link or motion capture is lost")


class TrackedObjectInfo(_Model):
    """An object tracked by motion capture (the paper's VICON markers)."""

    id: str = Field(description="motion-capture id of the object")
    category: str = Field(description="catalogue category of the tracked object, e.g. 'blue_box'")
    position: Vec3 = Field(description="world position (x, y, z) [m] of the object's footprint centre")


class ViewInfo(_Model):
    """One camera view of an observation."""

    view: View = Field(description="'top' = fixed camera above the arena; 'fpv' = the drone's RGB-D camera")
    width: int = Field(description="image width [px]")
    height: int = Field(description="image height [px]")
    has_depth: bool = Field(description="True for the FPV view (metric depth aligned with RGB)")
    camera_position: Vec3 = Field(description="camera centre in the world [m]")


# ---- observe ------------------------------------------------------------------------------------------------
class ObserveInput(_Input):
    refresh: bool = Field(default=True, description="take a new observation now; False returns the latest one")
    hover_first: bool = Field(default=True, description="when the drone stands on the floor, take off and hover at "
                                                        "flight altitude before taking the images (the views the "
                                                        "planners and detector are made for)")


class ObserveOutput(_Model):
    observation_id: str = Field(description="id of this observation; later tools work on the latest one")
    t: float = Field(description="observation time [s]")
    drone: DroneState = Field(description="drone state when the images were taken")
    views: list[ViewInfo] = Field(description="the two synchronized views; their images are attached as PNG")
    tracked_objects: list[TrackedObjectInfo] = Field(description="motion-capture poses (used to associate and "
                                                                  "monitor targets, not to detect them)")


# ---- select_views -------------------------------------------------------------------------------------------
class SelectViewsInput(_Input):
    targets: list[Phrase] = Field(min_length=1, max_length=12,
                                  description="target phrases from the instruction, e.g. ['blue box', 'drawer']")
    threshold: float | None = Field(default=None, ge=0.0, le=1.0,
                                    description="detection score threshold; default 0.3 (the paper)")


class ViewEvidence(_Model):
    """What one view shows of one target."""

    view: View
    detected: bool = Field(description="a detection with score >= threshold exists in this view")
    score: float = Field(description="best detection score in [0, 1] (0 when nothing was found)")
    box: PixelBox | None = Field(default=None, description="best detection's box")
    goal_px: Pixel | None = Field(default=None, description="box centre (row, col) [px], the paper's goal pixel")
    truncated: bool = Field(default=False, description="the box touches the image border (object partly outside)")
    occlusion: float = Field(default=0.0, description="FPV: fraction of the box whose depth is nearer than the "
                                                       "target (0 = clear, 1 = hidden); top: 0")
    distance_m: float | None = Field(default=None, description="horizontal distance drone -> target estimate [m]")
    within_fpv_range: bool = Field(default=False, description="FPV only: target within the FPV planner's range")
    world: Vec3 | None = Field(default=None, description="projected world point of the goal pixel [m]")
    tracked_object_id: str | None = Field(default=None, description="motion-capture object the best detection "
                                                                    "is associated with (within 0.5 m), if any")
    tracked_category: str | None = Field(default=None, description="that object's category")


class TargetViews(_Model):
    target: str = Field(description="the phrase as given")
    matched_category: str | None = Field(description="catalogue category the phrase was understood as; None if "
                                                     "nothing in the catalogue matches")
    evidence: list[ViewEvidence] = Field(description="one entry per view ('top', 'fpv')")
    recommended_view: View | None = Field(description="the view to navigate with; None when neither sees it")
    reason: str = Field(description="one line: why this view")


class SelectViewsOutput(_Model):
    observation_id: str
    targets: list[TargetViews]


# ---- ground -------------------------------------------------------------------------------------------------
class GroundInput(_Input):
    target: Phrase = Field(description="target phrase, e.g. 'the fire extinguisher'")
    view: View = Field(description="which view to ground in ('top' or 'fpv'), usually select_views' recommendation")
    threshold: float | None = Field(default=None, ge=0.0, le=1.0,
                                    description="detection score threshold; default 0.3 (the paper). Lower it "
                                                "to retry a target that was not found")
    max_candidates: int = Field(default=5, ge=1, le=20, description="at most this many detections are returned")


class GroundedCandidate(_Model):
    grounding_id: str = Field(description="id to pass to rank_candidates / plan_mission")
    phrase: str = Field(description="the phrase this box answers")
    category: str | None = Field(description="catalogue category of the phrase")
    score: float = Field(description="detection score in [0, 1]")
    box: PixelBox
    goal_px: Pixel = Field(description="box centre (row, col) [px], the goal pixel")
    world: Vec3 = Field(description="goal pixel projected to the world (top: known camera height; FPV: depth) [m]")
    tracked_object_id: str | None = Field(description="nearest motion-capture object within the association "
                                                      "radius (0.5 m), None if none")
    tracked_category: str | None = Field(default=None, description="category of that tracked object; when it "
                                                                   "differs from `category` the box is likely the "
                                                                   "wrong object")
    association_distance_m: float | None = Field(description="distance projected point -> tracked object [m]")
    doubt: str | None = Field(default=None, description="why this detection is likely not the target (under the "
                                                        "drone, on a tracked object of another category, or a kind "
                                                        "motion capture tracks with none tracked: a look-alike); "
                                                        "plan_mission refuses it. None: plausible")


class GroundOutput(_Model):
    observation_id: str
    view: View
    target: str
    matched_category: str | None
    candidates: list[GroundedCandidate] = Field(description="detections above threshold, best score first")


# ---- rank_candidates ----------------------------------------------------------------------------------------
class RankCandidatesInput(_Input):
    target: Phrase = Field(description="phrase of the candidates, e.g. 'landing pad' or 'medical bag'")
    criterion: Literal["least_cluttered", "nearest_to"] = Field(
        description="'least_cluttered': fewest obstacles around the candidate (landing sites); 'nearest_to': "
                    "closest to the `reference` target (e.g. medical bag nearest the person)")
    reference: Phrase | None = Field(default=None, description="phrase of the reference target for 'nearest_to' "
                                     "(grounded in `view`, else in the other view)")
    view: View = Field(default="top", description="view to ground candidates in; 'top' sees the whole arena")
    radius_m: float = Field(default=0.6, gt=0.0, le=3.0, description="clutter radius around each candidate [m]")
    threshold: float | None = Field(default=None, ge=0.0, le=1.0, description="detection score threshold")


class RankedCandidate(_Model):
    rank: int = Field(description="1 = best")
    candidate: GroundedCandidate
    metric: float = Field(description="clutter: occupied fraction within radius (lower is better); nearest_to: "
                                      "distance to the reference [m] (lower is better)")
    detail: str = Field(description="one line explaining the metric")


class RankCandidatesOutput(_Model):
    criterion: str
    ranked: list[RankedCandidate]
    best_grounding_id: str = Field(description="grounding_id of the best candidate, for plan_mission")
    reason: str


# ---- plan_mission -------------------------------------------------------------------------------------------
class LegRequest(_Input):
    target: Phrase = Field(description="target phrase")
    view: View | None = Field(default=None, description="view to navigate with; None = select_views' recommendation")
    grounding_id: Identifier | None = Field(default=None, description="a candidate from ground/rank_candidates; "
                                                                      "None = ground the target now and take the "
                                                                      "best detection")
    action: Literal["auto", "none", "land"] = Field(
        default="auto", description="what to do at the leg's goal: 'land' touches down there; 'auto' lands when "
                                    "the target is a landing site (or the instruction asks to land and this is "
                                    "the last leg); 'none' hovers")


class PlanMissionInput(_Input):
    targets: list[LegRequest] = Field(min_length=1, max_length=12, description="targets in the order the user named them")
    instruction: Text | None = Field(default=None, max_length=2000,
                                     description="the user's instruction; explicit order words ('first', 'then', "
                                                 "'after that') keep the given order")
    order: Literal["auto", "as_given", "optimize"] = Field(
        default="auto", description="'auto': keep the given order if the instruction has order words, else FPV "
                                    "legs first then shortest flight order; 'as_given'; 'optimize'")
    altitude_m: float | None = Field(default=None, gt=0.2, le=2.5, description="flight altitude [m]; default from config")


class MissionLeg(_Model):
    index: int
    target: str
    view: View
    planner: PlannerName = Field(description="diffusion planner used for the leg")
    goal_world: Vec3 = Field(description="where the drone flies to [m] (at flight altitude)")
    target_world: Vec3 = Field(description="where the target is [m]")
    goal_px: Pixel = Field(description="goal pixel in the leg's view at planning time")
    tracked_object_id: str | None = Field(description="motion-capture object used to verify completion")
    standoff_applied: bool = Field(default=False, description="the target lies inside an obstacle; the goal was "
                                                              "moved to a free standoff point beside it")
    grounding_id: str
    action: Literal["none", "land"] = Field(default="none", description="'land': touch down at the end of the leg")


class PlanMissionOutput(_Model):
    accepted: bool = Field(description="True when the plan passed validation")
    plan_id: str | None = Field(description="id for execute_mission; only accepted plans have one")
    legs: list[MissionLeg]
    order_reason: str = Field(description="why the legs are in this order")
    refusal: str | None = Field(default=None, description="why the plan was refused, and what to try")
    warnings: list[str] = Field(default_factory=list)


# ---- plan_trajectory ----------------------------------------------------------------------------------------
class PlanTrajectoryInput(_Input):
    plan_id: Identifier | None = Field(default=None, description="plan whose leg to preview; with leg_index")
    leg_index: int | None = Field(default=None, ge=0, le=1000, description="leg of plan_id to plan")
    view: View | None = Field(default=None, description="without a plan: the view (planner) to use")
    goal_world: WorldPoint | None = Field(default=None, description="without a plan: goal [m]")
    start_world: WorldPoint | None = Field(default=None, description="start [m]; default the drone's current "
                                                                     "position")
    seed: Seed = Field(default=0, description="sampling seed of the diffusion planner (0 … 2^31-1)")


class TrajectoryOutput(_Model):
    view: View
    planner: PlannerName
    planner_success: bool = Field(description="the diffusion planner returned a collision-free path to the goal")
    fallback: str | None = Field(default=None, description="'astar' when the flown path came from the A* fallback")
    path_px: list[Pixel] = Field(description="planned path in the view's pixels (row, col)")
    path_world: list[Vec3] = Field(description="the flyable path (waypoints) in the world [m]")
    length_m: float
    planning_time_s: float
    message: str = ""


# ---- execute_mission ----------------------------------------------------------------------------------------
class ExecuteMissionInput(_Input):
    plan_id: Identifier = Field(description="id of an accepted plan from plan_mission")
    leg_timeout_s: float = Field(default=60.0, gt=0.0, le=600.0, description="flight time limit per leg [s]")
    allow_astar_fallback: bool = Field(default=True, description="fly an A* path when the diffusion planner fails "
                                                                  "(recorded as a planner failure)")
    seed: Seed = Field(default=0, description="planner sampling seed (0 … 2^31-1)")


class FlownSummary(_Model):
    n_states: int
    duration_s: float
    path_length_m: float
    final_position: Vec3
    final_distance_m: float = Field(description="horizontal distance to the leg goal at the end [m]")
    max_speed_mps: float


class LegResult(_Model):
    index: int
    target: str
    view: View
    planner: PlannerName = Field(description="the planner that planned the leg: the view's own, or the other "
                                             "view's when the leg's camera could not show the goal")
    status: Literal["reached", "stalled", "failed", "aborted", "skipped"]
    planner_success: bool
    fallback: str | None = None
    planner_message: str | None = Field(default=None, description="why the diffusion planner's path was not "
                                                                   "flown (set when the A* fallback flew the leg)")
    planned_path_world: list[Vec3]
    flown: FlownSummary | None = None
    replans: int = Field(description="times the leg was replanned from the current position after a stall")
    cause: str | None = Field(default=None, description="why the leg did not reach its goal")
    action: Literal["none", "land"] = Field(default="none", description="the leg's end action")
    landed: bool | None = Field(default=None, description="land legs: the drone reported mode 'landed' at the end")


class MissionResult(_Model):
    plan_id: str
    success: bool = Field(description="every leg reached")
    legs: list[LegResult]
    duration_s: float
    collided: bool
    message: str


# ---- look_towards -------------------------------------------------------------------------------------------
class LookTowardsInput(_Input):
    target_world: tuple[Metres, Metres] | None = Field(
        default=None, description="world point (x, y) [m] to face, e.g. the world point of a target the top view "
                                  "sees only cut off at its border")
    yaw_deg: float | None = Field(default=None, ge=-360.0, le=360.0,
                                  description="absolute heading to face [deg], 0 = world +x, 90 = world +y")
    turn_deg: float | None = Field(default=None, ge=-360.0, le=360.0,
                                   description="turn by this much from the current heading [deg], + = left; "
                                               "e.g. 90 to scan for a target neither view shows")
    approach_m: float | None = Field(default=None, ge=0.8, le=2.5,
                                     description="with target_world: first fly to a free point about this far "
                                                 "from it [m] with a clear line of sight to it, then face it — to "
                                                 "look at a target that something hides from where the drone is")
    timeout_s: float = Field(default=15.0, gt=0.0, le=120.0, description="limit on the turn [s]")


class LookTowardsOutput(_Model):
    turned: bool = Field(description="the drone turned (False: it already faced that way)")
    yaw_before_deg: float
    yaw_after_deg: float
    position: Vec3 = Field(description="drone position after the turn [m]")
    observation_id: str = Field(description="the fresh observation taken after the turn (select_views uses it)")
    message: str


# ---- drone state / abort ------------------------------------------------------------------------------------
class GetDroneStateInput(_Input):
    pass


class AbortMissionInput(_Input):
    reason: Text = Field(default="user request", max_length=500, description="why the mission is aborted")


class AbortMissionOutput(_Model):
    aborted: bool = Field(description="a running mission was told to stop")
    command_sent: str | None = Field(description="command sent to the drone, e.g. 'hover'")
    message: str


class ReturnHomeInput(_Input):
    pass


class ReturnHomeOutput(_Model):
    landed: bool = Field(description="the drone reports 'landed'")
    at_home: bool = Field(description="it landed on its start pad (False: in place, it has no pad on record)")
    message: str
    drone: DroneState
