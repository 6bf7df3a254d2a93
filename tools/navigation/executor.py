"""Flying a validated plan: one small state machine per leg.

A leg starts PLANNING: take off if the drone is on the floor (the FPV planner and the detector need images from
flight altitude), take a fresh observation (an FPV leg thus plans on the FPV image at the drone's current pose,
after turning the drone to face its goal when the camera does not see it), and plan with the leg's planner, or
the other view's when the leg's camera cannot show its goal (``legs.planner_view``). When the first plan is the A*
fallback the leg goes HANDOVER once: a top-view diffusion path to a point from where the FPV camera sees the goal
(``legs.handover_point``), then PLANNING again from there (the A* plan that made it try is discarded). FLYING
watches ``Drone.fly_path`` with a :class:`monitor.LegMonitor`: reached (then LANDING for a land leg), stalled
(REPLANNING from where the drone is, up to ``max_replans``), or failed / aborted. A leg that is not reached ends
the mission; the remaining legs are skipped.

::

    PLANNING -> FLYING | HANDOVER | FAILED        HANDOVER -> PLANNING | FLYING (no handover point) | FAILED | ABORTED
    FLYING -> REACHED | LANDING | REPLANNING | STALLED | FAILED | ABORTED
    REPLANNING -> PLANNING                         LANDING -> REACHED | FAILED
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from drone_link.drone import FlightResult, FlightStatus
from tools.context import ProgressFn, ToolContext
from tools.errors import ToolError
from tools.navigation.flight import face_point, fly_to_point, land, take_off_if_landed
from tools.navigation.legs import DIFFUSION_PATH, handover_point, plan_leg, planner_view
from tools.navigation.monitor import LegMonitor
from tools.navigation.sky import waits_told
from tools.navigation.visibility import fpv_sees_floor_point
from tools.schemas import MissionLeg, PlanMissionOutput, TrajectoryOutput

ABORTED_BY_OPERATOR = "aborted by the operator"
PROGRESS_EVERY = 25  # monitor samples between "m to go" progress messages


class LegPhase(enum.StrEnum):
    PLANNING = "planning"      # take off if needed, observe, pick the planner, plan
    HANDOVER = "handover"      # fly to where the FPV camera sees the goal
    FLYING = "flying"
    REPLANNING = "replanning"  # stalled: plan again from the current position
    LANDING = "landing"
    REACHED = "reached"        # terminal phases: the leg's status
    STALLED = "stalled"
    FAILED = "failed"
    ABORTED = "aborted"
    SKIPPED = "skipped"


TERMINAL = {LegPhase.REACHED, LegPhase.STALLED, LegPhase.FAILED, LegPhase.ABORTED, LegPhase.SKIPPED}


@dataclass(frozen=True)
class ExecutionSettings:
    leg_timeout_s: float = 60.0
    allow_astar_fallback: bool = True
    seed: int = 0


@dataclass
class LegRun:
    """One leg as it is flown: its phase and everything its result reports."""

    leg: MissionLeg
    phase: LegPhase = LegPhase.PLANNING
    cause: str | None = None          # why it was not reached
    replans: int = 0                  # stall replans
    planner_ok: bool = True           # every plan flown came from a diffusion planner
    fallback: str | None = None
    planner_message: str | None = None
    planner_used: str | None = None   # the planner of the first plan flown (reported)
    first_plan: TrajectoryOutput | None = None
    switch: str | None = None         # why the latest plan's planner is not the leg's own
    plan: TrajectoryOutput | None = None  # the plan about to be flown
    handed_over: bool = False         # tried a handover already (once per leg)
    hop_path: list = field(default_factory=list)  # the path flown to the handover point, if any
    flights: list[FlightResult] = field(default_factory=list)
    landed: bool | None = None

    def end(self, phase: LegPhase, cause: str | None = None) -> LegPhase:
        self.cause = cause
        return phase

    @property
    def planned_path_world(self) -> list:
        return self.hop_path + (self.first_plan.path_world if self.first_plan else [])


@dataclass
class MissionRun:
    """A plan as it is flown: its legs' runs, in plan order."""

    legs: list[LegRun]
    started: float = field(default_factory=time.monotonic)
    stop_cause: str | None = None

    @property
    def flights(self) -> list[FlightResult]:
        return [f for run in self.legs for f in run.flights]

    @property
    def duration_s(self) -> float:
        """Sim seconds from the first flown state to the last (wall seconds when nothing flew)."""
        ts = [f.t for f in self.flights if len(f.t)]
        return float(ts[-1][-1] - ts[0][0]) if ts else time.monotonic() - self.started


class LegExecutor:
    """Runs one leg's state machine: one method per transition, each returning the next phase."""

    def __init__(self, ctx: ToolContext, settings: ExecutionSettings, n_legs: int,
                 progress: ProgressFn | None) -> None:
        self.ctx, self.settings, self.n, self.progress = ctx, settings, n_legs, progress
        self.transitions: dict[LegPhase, Callable[[LegRun], LegPhase]] = {
            LegPhase.PLANNING: self.plan, LegPhase.HANDOVER: self.hand_over, LegPhase.FLYING: self.fly,
            LegPhase.REPLANNING: self.replan, LegPhase.LANDING: self.land}

    # ---- driver -------------------------------------------------------------------------------------------
    def run(self, leg: MissionLeg) -> LegRun:
        run = LegRun(leg)
        self.say(run, 0.0, f"planning to '{leg.target}' with the {leg.planner} planner")
        while run.phase not in TERMINAL:
            run.phase = self.transitions[run.phase](run)
        self.report(run, 1.0, f"leg {leg.index + 1}/{self.n} '{leg.target}': {run.phase}"
                    + (" and landed" if run.landed else ""))
        return run

    def report(self, run: LegRun, frac: float, message: str) -> None:
        if self.progress is not None:
            self.progress(min(1.0, (run.leg.index + frac) / self.n), message)

    def say(self, run: LegRun, frac: float, message: str) -> None:
        self.report(run, frac, f"leg {run.leg.index + 1}/{self.n}: {message}")

    @property
    def aborted(self) -> bool:
        return self.ctx.abort_event.is_set()

    # ---- transitions --------------------------------------------------------------------------------------
    def plan(self, run: LegRun) -> LegPhase:
        ctx, leg = self.ctx, run.leg
        why = take_off_if_landed(ctx)
        if why:
            return run.end(LegPhase.FAILED, why)
        ctx.observe(refresh=True)
        view, run.switch = planner_view(ctx, leg.view, leg.goal_world[:2], can_turn=True)
        if run.switch:
            self.say(run, 0.04, run.switch)
        if view == "fpv" and not fpv_sees_floor_point(ctx, leg.goal_world[:2]):
            # the previous leg left the drone facing elsewhere: turn to the goal, then plan on what the FPV
            # camera sees (the FPV planner plans only towards goals in its image)
            self.turn_to_goal(run, 0.05)
        # a top-view leg the top-view planner cannot plan turns so that the FPV planner can try
        run.plan = plan_leg(ctx, view, leg.goal_world, seed=self.settings.seed + run.replans,
                            allow_fallback=self.settings.allow_astar_fallback, alternate=True,
                            face_goal=lambda: self.turn_to_goal(run, 0.06))
        if run.plan.fallback and not run.handed_over:
            return LegPhase.HANDOVER
        return self.accept_plan(run)

    def accept_plan(self, run: LegRun) -> LegPhase:
        """Count the plan about to be flown in the leg's record: FLYING, or FAILED when it has no path."""
        traj = run.plan
        run.planner_used = run.planner_used or traj.planner
        if run.switch and run.planner_message is None and not traj.planner_success:
            run.planner_message = f"{run.switch}; {traj.message}"
        run.planner_ok &= traj.planner_success
        run.fallback = run.fallback or traj.fallback
        if not traj.planner_success and run.planner_message is None:
            run.planner_message = traj.message
        run.first_plan = run.first_plan or traj
        if not traj.path_world:
            return run.end(LegPhase.FAILED, f"no path: {traj.message}")
        return LegPhase.FLYING

    def hand_over(self, run: LegRun) -> LegPhase:
        """Fly a top-view diffusion path to the leg's handover point, from where the FPV planner sees the goal;
        without such a point (or a diffusion path to it) the A* plan is flown."""
        ctx, leg = self.ctx, run.leg
        run.handed_over = True
        altitude = float(leg.goal_world[2])
        p = handover_point(ctx, ctx.drone_state().position[:2], leg.goal_world[:2], altitude)
        if p is None:
            return self.accept_plan(run)
        hop, res = fly_to_point(ctx, p, altitude, timeout_s=self.settings.leg_timeout_s, allow_fallback=False,
                                seed=self.settings.seed + run.replans, say=lambda m: self.say(run, 0.08, m),
                                purpose="from where the FPV camera sees the goal")
        if res is None:
            return self.accept_plan(run)
        run.hop_path = hop.path_world
        run.flights.append(res)
        if res.status in (FlightStatus.REACHED, FlightStatus.STALLED) and not self.aborted:
            return LegPhase.PLANNING  # plan the rest of the leg from here
        if self.aborted:
            return run.end(LegPhase.ABORTED, ABORTED_BY_OPERATOR)
        return run.end(LegPhase.FAILED, f"{res.status} on the way to the handover point: {res.reason}")

    def fly(self, run: LegRun) -> LegPhase:
        ctx, leg, traj = self.ctx, run.leg, run.plan
        monitor = LegMonitor(leg.goal_world[:2], ctx.config, abort=ctx.abort_event, target_fn=self.target_fn(leg))

        def on_state(_state) -> None:
            d = monitor.last_distance
            if math.isfinite(d) and monitor.samples % PROGRESS_EVERY == 0:
                self.report(run, 0.5, f"leg {leg.index + 1}/{self.n} '{leg.target}': {d:.2f} m to go")

        # a note: planned by the other view's planner, or through a relay point
        note = f" ({traj.message})" if traj.planner_success and traj.message != DIFFUSION_PATH else ""
        self.say(run, 0.1, f"flying {traj.length_m:.2f} m" + (" (A* fallback)" if traj.fallback else "") + note)
        with waits_told(ctx.drone, lambda m: self.say(run, 0.1, m)):  # "waiting for drone1's path: ..."
            res = ctx.drone.fly_path(np.asarray(traj.path_world, float), timeout_s=self.settings.leg_timeout_s,
                                     monitor=monitor, on_state=on_state)
        run.flights.append(res)
        if res.status == FlightStatus.REACHED:
            return LegPhase.LANDING if leg.action == "land" and not self.aborted else run.end(LegPhase.REACHED)
        if res.status == FlightStatus.STALLED and run.replans < ctx.config.max_replans and not self.aborted:
            return LegPhase.REPLANNING
        if self.aborted or res.status == FlightStatus.ABORTED:
            return run.end(LegPhase.ABORTED, ABORTED_BY_OPERATOR)
        if res.status == FlightStatus.STALLED:
            return run.end(LegPhase.STALLED, f"stalled after {run.replans} replans: {res.reason}")
        return run.end(LegPhase.FAILED, f"{res.status}: {res.reason}")

    def replan(self, run: LegRun) -> LegPhase:
        run.replans += 1
        self.say(run, 0.3, f"stalled, replanning from the current position ({run.replans}/"
                           f"{self.ctx.config.max_replans})")
        return LegPhase.PLANNING

    def land(self, run: LegRun) -> LegPhase:
        self.say(run, 0.9, f"landing at '{run.leg.target}'")
        run.landed, why = land(self.ctx)
        return run.end(LegPhase.REACHED) if run.landed else run.end(LegPhase.FAILED, f"landing failed: {why}")

    # ---- helpers ------------------------------------------------------------------------------------------
    def turn_to_goal(self, run: LegRun, frac: float) -> bool:
        """Face the leg's goal and observe again; False (and why, as progress) when the drone did not turn."""
        ctx, leg = self.ctx, run.leg
        self.say(run, frac, f"turning towards '{leg.target}'")
        try:
            turned, how = face_point(ctx, leg.goal_world[:2])
        except ToolError as e:
            self.say(run, frac, f"could not turn ({e.message})")
            return False
        ctx.observe(refresh=True)
        if not turned:
            self.say(run, frac, how)
        return turned or fpv_sees_floor_point(ctx, leg.goal_world[:2])

    def target_fn(self, leg: MissionLeg):
        """The leg monitor's goal refresh: the tracked target's pose, when the goal is the target itself."""
        if leg.standoff_applied or leg.tracked_object_id is None:
            return None

        def tracked_position():
            for o in self.ctx.tracked_objects():
                if o.id == leg.tracked_object_id:
                    return o.position[:2]
            return None
        return tracked_position


def fly_mission(ctx: ToolContext, plan: PlanMissionOutput, settings: ExecutionSettings,
                progress: ProgressFn | None = None) -> MissionRun:
    """Fly ``plan`` leg by leg (the caller holds the drone's mission lock); the first leg not reached stops it."""
    legs = LegExecutor(ctx, settings, len(plan.legs), progress)
    mission = MissionRun(legs=[])
    for leg in plan.legs:
        if mission.stop_cause is not None:
            mission.legs.append(LegRun(leg, phase=LegPhase.SKIPPED, cause=mission.stop_cause, planner_ok=False))
            continue
        run = legs.run(leg)
        mission.legs.append(run)
        if run.phase != LegPhase.REACHED:
            mission.stop_cause = f"mission stopped at leg {leg.index}: {run.cause}"
    return mission
