"""Small stand-in tools for testing the server's machinery (MCP, REST, agents) independently of tools/.

They use the real ``tools.schemas`` models and the real ``ToolSpec`` shape, so the server code under test is the
same that serves the real registry; what they compute is deliberately trivial and scripted (a fixed scene of
known objects), which is what a transport test needs. Tests of the real tools live in test_real_tools.py.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import cv2
import numpy as np
from pydantic import BaseModel

from drone_link.drone import CommandReply, FlightResult, LinkEvent, Telemetry
from drone_link.lease import DroneLease
from drone_link.wire.messages import Mode, StateFlags
from tools import schemas as S
from tools.errors import TargetNotFound, UnknownId


@dataclass(frozen=True)
class FakeSpec:
    name: str
    func: Callable
    input_model: type[BaseModel]
    output_model: type[BaseModel]
    description: str
    read_only: bool
    destructive: bool
    returns_images: bool = False


# object -> (view that sees it best, world xy)
OBJECTS = {
    "blue box": ("top", (0.8, 0.6)), "black box": ("top", (-0.9, 0.7)), "fire extinguisher": ("fpv", (0.3, -0.2)),
    "drawer": ("fpv", (-0.2, 0.1)), "briefcase": ("fpv", (0.4, -0.4)), "vacuum cleaner": ("top", (1.0, -0.8)),
    "heater": ("fpv", (-0.3, -0.3)), "water can": ("top", (-1.0, -0.9)),
}
# seen only cut off at the top view's border until the drone turns towards it (look_towards); then whole in FPV
NEEDS_A_LOOK = {"person": (1.2, 0.2)}
# hidden from both views at the start position; seen (top view) once the drone has flown away from it
HIDDEN_FROM_START = {"toolbox": (-1.1, 1.1)}
# tracked by motion capture but seen by neither camera until the drone approaches it (look_towards approach_m)
HIDDEN_UNTIL_APPROACHED = {"crate": (1.0, 1.0)}
START = (0.0, -1.1)
LANDING_SITES = [("landing site", (0.9, -1.0), 0.35), ("landing site", (-0.9, 1.0), 0.05)]


@dataclass
class FakeContext:
    """What the fake tools share (like tools.context.ToolContext): drone position, plans, the drone's lease."""

    leg_time_s: float = 0.02
    position: list[float] = field(default_factory=lambda: [*START, 0.0])
    plans: dict = field(default_factory=dict)
    groundings: dict = field(default_factory=dict)
    lease: DroneLease = field(default_factory=DroneLease)
    observed: int = 0
    looks: int = 0
    approached: bool = False
    closed: bool = False

    @property
    def abort_event(self) -> threading.Event:
        return self.lease.abort

    def view_png(self, view: str) -> bytes:
        img = np.zeros((48, 64, 3), np.uint8)
        img[..., 0 if view == "top" else 2] = 200  # top = blue-ish, fpv = red-ish (BGR)
        ok, buf = cv2.imencode(".png", img)
        assert ok
        return buf.tobytes()

    def drone_state(self) -> S.DroneState:
        return S.DroneState(t=0.0, position=tuple(self.position), mode="hover")

    def close(self) -> None:
        self.closed = True


class FakeDrone:
    """An in-memory ``drone_link.drone.Drone``: hovers at the start, refuses to fly (the fake tools move
    ``FakeContext.position`` themselves) and keeps its event subscribers, so a test can play link events."""

    drone_id = "fake0"

    def __init__(self) -> None:
        self.callbacks: list[Callable[[LinkEvent], None]] = []

    def state(self) -> Telemetry:
        x = np.array([*START, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        return Telemetry(t=0.0, x=x, mode=Mode.HOVER, seq=0, flags=int(StateFlags.AIRBORNE))

    def wait_for(self, pred: Callable[[Telemetry], bool], timeout_s: float, *,
                 sim_timeout_s: float | None = None) -> Telemetry | None:
        st = self.state()
        return st if pred(st) else None

    def fly_path(self, waypoints: np.ndarray, *, timeout_s: float, monitor=None,
                 on_state: Callable[[Telemetry], None] | None = None) -> FlightResult:
        raise NotImplementedError("the fake tools fly without a link")

    def command(self, name: str, timeout_s: float = 2.0, *, arg: float | None = None) -> CommandReply:
        return CommandReply(accepted=name == "hold", reason="fake", mode=Mode.HOVER)

    def subscribe_events(self, cb: Callable[[LinkEvent], None]) -> Callable[[], None]:
        self.callbacks.append(cb)
        return lambda: self.callbacks.remove(cb)

    def close(self) -> None:
        pass


def _box(xy) -> S.PixelBox:
    r, c = 24 + 10 * xy[1], 32 + 10 * xy[0]
    return S.PixelBox(row_min=r - 3, col_min=c - 3, row_max=r + 3, col_max=c + 3)


def _norm(target: str) -> str:
    t = target.lower().strip()
    for art in ("the ", "a "):
        t = t.removeprefix(art)
    return {"suitcase": "briefcase", "extinguisher": "fire extinguisher", "landing pad": "landing site"}.get(t, t)


def _known(ctx: FakeContext, target: str):
    """(best view, world xy) of what the views show of ``target`` now, or None."""
    t = _norm(target)
    if t in HIDDEN_FROM_START and math.dist(ctx.position[:2], START) > 0.3:
        return "top", HIDDEN_FROM_START[t]
    if t in HIDDEN_UNTIL_APPROACHED and ctx.approached:
        return "fpv", HIDDEN_UNTIL_APPROACHED[t]
    return OBJECTS.get(t)


def observe(ctx: FakeContext, inp: S.ObserveInput, progress=None) -> S.ObserveOutput:
    ctx.observed += 1
    views = [S.ViewInfo(view="fpv", width=64, height=48, has_depth=True, camera_position=tuple(ctx.position)),
             S.ViewInfo(view="top", width=64, height=48, has_depth=False, camera_position=(0.0, 0.0, 3.0))]
    return S.ObserveOutput(observation_id=f"obs-{ctx.observed}", t=0.0,
                           drone=S.DroneState(t=0.0, position=tuple(ctx.position), mode="idle"), views=views,
                           tracked_objects=[S.TrackedObjectInfo(id=k.replace(" ", "_"), category=k.replace(" ", "_"),
                                                                position=(*xy, 0.0)) for k, (_, xy) in OBJECTS.items()]
                           + [S.TrackedObjectInfo(id=k, category=k, position=(*xy, 0.0))
                              for k, xy in {**NEEDS_A_LOOK, **HIDDEN_UNTIL_APPROACHED}.items()])


def select_views(ctx: FakeContext, inp: S.SelectViewsInput, progress=None) -> S.SelectViewsOutput:
    out = []
    for t in inp.targets:
        if _norm(t) in NEEDS_A_LOOK:
            xy = (*NEEDS_A_LOOK[_norm(t)], 0.0)
            seen = ctx.looks > 0
            ev = [S.ViewEvidence(view="top", detected=True, score=0.5, truncated=True, world=xy),
                  S.ViewEvidence(view="fpv", detected=seen, score=0.8 if seen else 0.0, within_fpv_range=seen,
                                 world=xy if seen else None)]
            out.append(S.TargetViews(target=t, matched_category=_norm(t), evidence=ev,
                                     recommended_view="fpv" if seen else "top",
                                     reason="whole in FPV" if seen else "cut off at the top border"))
            continue
        known = _known(ctx, t)
        ev = [S.ViewEvidence(view=v, detected=bool(known), score=0.8 if known and known[0] == v else 0.4 if known else 0.0)
              for v in ("top", "fpv")]
        category = _norm(t) if known or _norm(t) in {**HIDDEN_FROM_START, **HIDDEN_UNTIL_APPROACHED} else None
        out.append(S.TargetViews(target=t, matched_category=category, evidence=ev,
                                 recommended_view=known[0] if known else None,
                                 reason="best score" if known else "not seen"))
    return S.SelectViewsOutput(observation_id=f"obs-{ctx.observed}", targets=out)


def ground(ctx: FakeContext, inp: S.GroundInput, progress=None) -> S.GroundOutput:
    known = _known(ctx, inp.target) or (("fpv", NEEDS_A_LOOK[_norm(inp.target)])
                                               if _norm(inp.target) in NEEDS_A_LOOK else None)
    if known is None:
        raise TargetNotFound(f"no detection of {inp.target!r} above threshold in the {inp.view} view",
                             hint="rephrase the target or lower the threshold")
    gid = f"g{len(ctx.groundings) + 1}"
    cand = S.GroundedCandidate(grounding_id=gid, phrase=inp.target, category=_norm(inp.target), score=0.8,
                               box=_box(known[1]), goal_px=_box(known[1]).center, world=(*known[1], 0.0),
                               tracked_object_id=_norm(inp.target).replace(" ", "_"), association_distance_m=0.1,
                               tracked_category=_norm(inp.target).replace(" ", "_"))
    ctx.groundings[gid] = cand
    return S.GroundOutput(observation_id=f"obs-{ctx.observed}", view=inp.view, target=inp.target,
                          matched_category=_norm(inp.target), candidates=[cand])


def look_towards(ctx: FakeContext, inp: S.LookTowardsInput, progress=None) -> S.LookTowardsOutput:
    ctx.looks += 1
    ctx.observed += 1
    if inp.approach_m is not None:
        ctx.approached = True
        ctx.position = [inp.target_world[0] - inp.approach_m, inp.target_world[1], 1.0]
    return S.LookTowardsOutput(turned=True, yaw_before_deg=90.0, yaw_after_deg=0.0, position=tuple(ctx.position),
                               observation_id=f"obs-{ctx.observed}", message="turned")


def rank_candidates(ctx: FakeContext, inp: S.RankCandidatesInput, progress=None) -> S.RankCandidatesOutput:
    if _norm(inp.target) != "landing site":
        raise TargetNotFound(f"no candidates for {inp.target!r}", hint="rephrase")
    ranked = []
    for phrase, xy, clutter in sorted(LANDING_SITES, key=lambda s: s[2]):
        gid = f"g{len(ctx.groundings) + 1}"
        cand = S.GroundedCandidate(grounding_id=gid, phrase=phrase, category="landing_site", score=0.9, box=_box(xy),
                                   goal_px=_box(xy).center, world=(*xy, 0.0), tracked_object_id=None,
                                   association_distance_m=None)
        ctx.groundings[gid] = cand
        ranked.append(S.RankedCandidate(rank=len(ranked) + 1, candidate=cand, metric=clutter, detail="clutter"))
    return S.RankCandidatesOutput(criterion=inp.criterion, ranked=ranked, best_grounding_id=ranked[0].candidate.grounding_id,
                                  reason="least occupied surroundings")


def plan_mission(ctx: FakeContext, inp: S.PlanMissionInput, progress=None) -> S.PlanMissionOutput:
    legs = []
    for i, req in enumerate(inp.targets):
        if req.grounding_id not in ctx.groundings:
            raise UnknownId(f"no grounding {req.grounding_id!r}", hint="call ground first")
        g = ctx.groundings[req.grounding_id]
        view = req.view or "top"
        legs.append(S.MissionLeg(index=i, target=req.target, view=view, planner=S.PLANNER_OF_VIEW[view],
                                 goal_world=(g.world[0], g.world[1], 1.0), target_world=g.world, goal_px=g.goal_px,
                                 tracked_object_id=g.tracked_object_id, grounding_id=g.grounding_id))
    if inp.order != "as_given":  # FPV legs first, as the paper's plans
        legs.sort(key=lambda leg: leg.view != "fpv")
        legs = [leg.model_copy(update={"index": i}) for i, leg in enumerate(legs)]
    plan_id = f"plan-{len(ctx.plans) + 1}"
    plan = S.PlanMissionOutput(accepted=True, plan_id=plan_id, legs=legs, order_reason="fpv legs first")
    ctx.plans[plan_id] = plan
    return plan


def plan_trajectory(ctx: FakeContext, inp: S.PlanTrajectoryInput, progress=None) -> S.TrajectoryOutput:
    if inp.plan_id not in ctx.plans:
        raise UnknownId(f"no validated plan {inp.plan_id!r}", hint="call plan_mission")
    leg = ctx.plans[inp.plan_id].legs[inp.leg_index or 0]
    start, goal = np.array(ctx.position[:2]), np.array(leg.goal_world[:2])
    pts = [tuple(map(float, (*(start + (goal - start) * s), 1.0))) for s in np.linspace(0, 1, 5)]
    return S.TrajectoryOutput(view=leg.view, planner=leg.planner, planner_success=True, path_px=[(0.0, 0.0)] * 5,
                              path_world=pts, length_m=float(np.linalg.norm(goal - start)), planning_time_s=0.01)


def execute_mission(ctx: FakeContext, inp: S.ExecuteMissionInput, progress=None) -> S.MissionResult:
    if inp.plan_id not in ctx.plans:
        raise UnknownId(f"no validated plan {inp.plan_id!r}", hint="call plan_mission and use its plan_id")
    ctx.abort_event.clear()
    plan = ctx.plans[inp.plan_id]
    results = []
    t0 = time.monotonic()
    for leg in plan.legs:
        start = list(ctx.position)
        steps = 10
        if progress is not None:
            progress(len(results) / len(plan.legs), f"leg {leg.index + 1}: taking off towards {leg.target}")
        for k in range(steps):
            if ctx.abort_event.is_set():
                results.append(S.LegResult(index=leg.index, target=leg.target, view=leg.view, planner=leg.planner,
                                           status="aborted", planner_success=True, planned_path_world=[], replans=0,
                                           cause="aborted"))
                return S.MissionResult(plan_id=inp.plan_id, success=False, legs=results,
                                       duration_s=time.monotonic() - t0, collided=False, message="aborted")
            ctx.abort_event.wait(ctx.leg_time_s / steps)  # sleeps, but wakes at once on abort
            if progress is not None:
                progress((len(results) + (k + 1) / steps) / len(plan.legs), f"leg {leg.index + 1}: {leg.target}")
        ctx.position = [leg.goal_world[0], leg.goal_world[1], 1.0]
        flown = S.FlownSummary(n_states=steps, duration_s=ctx.leg_time_s,
                               path_length_m=math.dist(start[:2], ctx.position[:2]), final_position=tuple(ctx.position),
                               final_distance_m=0.05, max_speed_mps=0.5)
        results.append(S.LegResult(index=leg.index, target=leg.target, view=leg.view, planner=leg.planner,
                                   status="reached", planner_success=True,
                                   planned_path_world=[tuple(start), tuple(ctx.position)], flown=flown, replans=0))
    return S.MissionResult(plan_id=inp.plan_id, success=True, legs=results, duration_s=time.monotonic() - t0,
                           collided=False, message="all legs reached")


def get_drone_state(ctx: FakeContext, inp: S.GetDroneStateInput, progress=None) -> S.DroneState:
    return S.DroneState(t=0.0, position=tuple(ctx.position), mode="hover")


def abort_mission(ctx: FakeContext, inp: S.AbortMissionInput, progress=None) -> S.AbortMissionOutput:
    ctx.abort_event.set()
    return S.AbortMissionOutput(aborted=True, command_sent="hover", message=inp.reason)


def broken(ctx: FakeContext, inp: S.GetDroneStateInput, progress=None) -> S.DroneState:
    raise RuntimeError("secret internal detail")


FAKE_TOOLS = [
    FakeSpec("observe", observe, S.ObserveInput, S.ObserveOutput, "Observe both views.", True, False, True),
    FakeSpec("select_views", select_views, S.SelectViewsInput, S.SelectViewsOutput, "Pick views.", True, False),
    FakeSpec("look_towards", look_towards, S.LookTowardsInput, S.LookTowardsOutput, "Turn.", False, True),
    FakeSpec("ground", ground, S.GroundInput, S.GroundOutput, "Ground a target.", True, False),
    FakeSpec("rank_candidates", rank_candidates, S.RankCandidatesInput, S.RankCandidatesOutput, "Rank.", True, False),
    FakeSpec("plan_mission", plan_mission, S.PlanMissionInput, S.PlanMissionOutput, "Plan.", True, False),
    FakeSpec("plan_trajectory", plan_trajectory, S.PlanTrajectoryInput, S.TrajectoryOutput, "Preview.", True, False),
    FakeSpec("execute_mission", execute_mission, S.ExecuteMissionInput, S.MissionResult, "Fly.", False, True),
    FakeSpec("get_drone_state", get_drone_state, S.GetDroneStateInput, S.DroneState, "State.", True, False),
    FakeSpec("abort_mission", abort_mission, S.AbortMissionInput, S.AbortMissionOutput, "Abort.", False, False),
]
BROKEN_TOOL = FakeSpec("broken", broken, S.GetDroneStateInput, S.DroneState, "Always crashes.", True, False)
