"""The tool list the server serves (MCP tools and REST routes come from the same entries).

Every tool is ``func(ctx: ToolContext, inp: InputModel, progress: ProgressFn | None = None) -> OutputModel``.
``read_only`` and ``destructive`` become MCP annotations (readOnlyHint / destructiveHint); ``description`` is
the tool description the LLM reads (parameter docs come from the input model's ``Field(description=...)``).
Errors are :class:`tools.errors.ToolError` subclasses with a message and a hint.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from pydantic import BaseModel

from tools import schemas as S
from tools.execute import abort_mission, execute_mission
from tools.grounding import ground
from tools.home import return_home
from tools.look import look_towards
from tools.mission import plan_mission
from tools.observe import get_drone_state, observe
from tools.ranking import rank_candidates
from tools.trajectory import plan_trajectory
from tools.views import select_views


@dataclass(frozen=True)
class ToolSpec:
    name: str
    func: Callable
    input_model: type[BaseModel]
    output_model: type[BaseModel]
    description: str
    read_only: bool
    destructive: bool
    returns_images: bool = False  # the server attaches ctx.view_png('top'|'fpv') as image content


TOOLS: list[ToolSpec] = [
    ToolSpec("observe", observe, S.ObserveInput, S.ObserveOutput,
             "Take a synchronized observation: the fixed top-view camera image and the drone's FPV (RGB-D) "
             "image, the drone state and motion-capture object poses. Both images are attached. Call first, and "
             "again whenever the scene or the drone has changed.", read_only=True, destructive=False,
             returns_images=True),
    ToolSpec("select_views", select_views, S.SelectViewsInput, S.SelectViewsOutput,
             "For each target phrase, report what each view shows (score, box, truncation, occlusion, distance, "
             "FPV planner range) and recommend the view to navigate with, with a one-line reason. You may "
             "override the recommendation.", read_only=True, destructive=False),
    ToolSpec("look_towards", look_towards, S.LookTowardsInput, S.LookTowardsOutput,
             "Turn the drone in place so its FPV camera faces a world point, a heading, or a relative turn, then "
             "take a fresh observation. Use it when select_views finds a target in neither view whole (the top "
             "view cuts it off at its border, or nothing sees it): face the partial sighting's world point, or "
             "turn 90 deg at a time to scan, and call select_views again. With approach_m (and target_world) it "
             "first flies to a free point that far from the point with a clear line of sight to it: for a "
             "target motion capture places where neither camera sees it from here (behind furniture). Moves the "
             "real vehicle (a few cm; with approach_m, up to a few metres).",
             read_only=False, destructive=True),
    ToolSpec("ground", ground, S.GroundInput, S.GroundOutput,
             "Open-vocabulary grounding of one target phrase in one view: boxes with scores >= threshold (0.3), "
             "the goal pixel (box centre), its world point and the associated motion-capture object. Fails with "
             "target_not_found and a hint (rephrase, lower the threshold, other view) when nothing matches.",
             read_only=True, destructive=False),
    ToolSpec("rank_candidates", rank_candidates, S.RankCandidatesInput, S.RankCandidatesOutput,
             "Rank several detections of one phrase: the least cluttered (e.g. landing site) or the nearest to a "
             "reference target (e.g. medical bag nearest the person). Returns the best grounding_id.",
             read_only=True, destructive=False),
    ToolSpec("plan_mission", plan_mission, S.PlanMissionInput, S.PlanMissionOutput,
             "Order the targets into navigation legs (target, view, planner, goal world point, tracked object), "
             "honouring explicit order words; validate goals (geofence, reachable, standoff from obstacles). "
             "Only an accepted plan gets a plan_id for execute_mission; a refused plan says why.",
             read_only=True, destructive=False),
    ToolSpec("plan_trajectory", plan_trajectory, S.PlanTrajectoryInput, S.TrajectoryOutput,
             "Preview the diffusion planner's trajectory for a leg of a plan (or a view + goal) from the current "
             "observation, without flying.", read_only=True, destructive=False),
    ToolSpec("execute_mission", execute_mission, S.ExecuteMissionInput, S.MissionResult,
             "Fly an accepted plan leg by leg: plan each leg with its view's diffusion planner from a fresh "
             "observation, stream it to the drone, monitor reached / stalled (replan) / failed, and report "
             "per-leg results. Moves the real vehicle.", read_only=False, destructive=True),
    ToolSpec("get_drone_state", get_drone_state, S.GetDroneStateInput, S.DroneState,
             "The drone's current position, velocity, heading and mode.", read_only=True, destructive=False),
    ToolSpec("return_home", return_home, S.ReturnHomeInput, S.ReturnHomeOutput,
             "Fly back to the start pad and land there (in place, over clear floor only, when the drone has no "
             "pad or no way home now; a drone on the floor stays there). In a fleet, call it for a drone whose "
             "share of the mission is done, so it holds no airspace the others need. Moves the real vehicle.",
             read_only=False, destructive=True),
    ToolSpec("abort_mission", abort_mission, S.AbortMissionInput, S.AbortMissionOutput,
             "Stop the running mission and make the drone hover in place. Safe to call at any time.",
             read_only=False, destructive=False),
]

TOOLS_BY_NAME: dict[str, ToolSpec] = {t.name: t for t in TOOLS}


def get_tool(name: str) -> ToolSpec:
    from tools.errors import InvalidRequest

    if name not in TOOLS_BY_NAME:
        raise InvalidRequest(f"unknown tool {name!r}", f"use one of {sorted(TOOLS_BY_NAME)}")
    return TOOLS_BY_NAME[name]
