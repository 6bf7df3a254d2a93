"""``agentic-diffusion bench scenarios [--file F ...] [--trials N] [--json FILE] [--agent offline|claude]``

The paper's four scenarios end to end, judged from what happened in the simulator. Each trial builds the
scenario's trial scene (``sim.scenario``), then runs every request of the scenario in one conversation through
the demo's stack: agent -> in-memory MCP client -> ``server.mcp_server`` -> tools -> diffusion planners ->
zenoh link -> onboard NMPC -> simulated vehicle, on the simulated clock. The only additions are observers: a
recording wrapper around the drone client (every ``fly_path``: waypoints, the link's result, and the plant's
true state at every link state) and the visibility oracle (``bench.oracle``), evaluated at the start of each
request and again at the pose where the agent last asked ``select_views`` about each target.

Judging (``judge_request``, per request; a trial succeeds when all its requests do):

- each plan leg is attributed to the scene object its goal stands at: footprint distance <= ``MATCH_RADIUS_M``
  (the standoff of an obstacle target lies ~0.4 m outside it) and no other object more than ``MATCH_SLACK_M``
  nearer (flat non-obstacles such as pads only compete with flat targets); a leg "serves" an expected target when that object is the target (by id or category);
- a target is reached when the plant's true horizontal position came within ``REACH_TOLERANCE_M`` (0.25 m, the
  leg monitor's default) of its leg's goal during that leg's flights;
- every expected target reached, in the expected order (leg order); no collision (the plant's contact flag); no
  failsafe that ended a flight ('failsafe' status); for ``land: true`` the drone ends on the floor inside the
  expected pad's footprint.

Metrics per scenario: success rate, view agreement with the oracle, planning latency (instruction -> the first
planned path handed to the link, wall s; and -> the first path reference sent), flight time (sim s), true path
length, replans (stall replans by the executor; NMPC escapes separately), collisions, failsafe events (failsafe
flights + failsafe holds resumed), legs flown on the diffusion planner vs the A* fallback. See docs/scenarios.md.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import statistics
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tools.context import REACH_TOLERANCE_M

RESULTS_DIR = Path(__file__).with_name("results")
DEFAULT_FILES = ["scenario1", "scenario2", "scenario3", "scenario4"]
# 4 x 10 trials measured 394 s and 653 s of wall time on this 2-core machine under the team's load (9.8-16.3 s a
# trial, most trials of scenarios 1 and 3 still stopping at detection); 8 keeps the default run under 10 minutes at
# the slower rate. ``--trials 10`` is the paper's count.
DEFAULT_TRIALS = 8
MATCH_RADIUS_M = 0.6    # a leg goal "at" an object: inflation 0.25 + standoff 0.15 + slack
MATCH_SLACK_M = 0.15    # ...and no other object clearly nearer
LANDED_Z_M = 0.08
# a refusal "with advice" suggests something to do: another name, a lower threshold, moving the drone
ADVICE_RE = re.compile(r"\b(try|ask|move|check|rephrase|another name|synonym|lower)\b", re.IGNORECASE)


# ---- judging (pure; tests feed synthetic tracks) -----------------------------------------------------------------
@dataclass
class LegTrack:
    """One plan leg as flown. goal_xy: (2,) [m]; t: (T,) sim s; xy: (T, 2) true horizontal positions [m]."""

    index: int
    target: str
    view: str
    goal_xy: np.ndarray
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


@dataclass
class TargetVerdict:
    target: str
    object_id: str | None = None
    leg: int | None = None
    view: str | None = None
    reached: bool = False
    min_distance_m: float | None = None


@dataclass
class RequestVerdict:
    success: bool
    reasons: list[str]
    targets: list[TargetVerdict]
    order_ok: bool
    landed_ok: bool | None
    success_any_order: bool = False  # every check but the order (the scenario's order is the paper agent's)


def _matches(obj, target: str) -> bool:
    return obj.id == target or obj.category == target


def object_at_goal(scene, goal_xy) -> Any | None:
    """The scene object a leg goal stands at (see the module docstring), or None."""
    from bench.oracle import footprint_distance

    d = sorted(((footprint_distance(o, goal_xy), i) for i, o in enumerate(scene.objects)))
    if not d or d[0][0] > MATCH_RADIUS_M:
        return None
    return scene.objects[d[0][1]]


def _nearest_match(scene, goal_xy, target: str):
    from bench.oracle import footprint_distance

    own = [o for o in scene.objects if _matches(o, target)]
    return min(own, key=lambda o: footprint_distance(o, goal_xy)) if own else None


def _serves(scene, goal_xy, target: str) -> bool:
    from bench.oracle import footprint_distance

    own = [footprint_distance(o, goal_xy) for o in scene.objects if _matches(o, target)]
    if not own or min(own) > MATCH_RADIUS_M:
        return False
    # a flat pad next to an obstacle target does not compete: goals may hover over one on the way
    flat_target = not any(o.obstacle for o in scene.objects if _matches(o, target))
    others = [footprint_distance(o, goal_xy) for o in scene.objects
              if not _matches(o, target) and (o.obstacle or flat_target)]
    return not others or min(own) <= min(others) + MATCH_SLACK_M


def _leg_distances(leg: LegTrack) -> np.ndarray:
    """(T,) true horizontal distances [m] of the leg's track to its goal."""
    return np.hypot(*(leg.xy - leg.goal_xy[None, :2]).T) if len(leg.xy) else np.zeros(0)


def assign_legs(scene, targets: list[str], legs: list[LegTrack]) -> list[LegTrack | None]:
    """The leg credited to each target (None: no leg went to it), at most one target per leg: of the assignments
    of legs to the targets they serve (``_serves``), one that credits the most targets, then the most reached ones,
    then the goals nearest their objects' footprints. Targets close together can each be served by a leg goal
    between them; giving each target the first serving leg in visit order would let one take the leg that went
    to its neighbour and leave the neighbour's own leg to nobody."""
    from scipy.optimize import linear_sum_assignment

    from bench.oracle import footprint_distance

    if not targets or not legs:
        return [None] * len(targets)
    cost = np.zeros((len(targets), len(legs)))
    serves = np.zeros_like(cost, dtype=bool)
    for i, target in enumerate(targets):
        for j, leg in enumerate(legs):
            if _serves(scene, leg.goal_xy, target):
                dist = _leg_distances(leg)
                reached = bool(len(dist) and dist.min() <= REACH_TOLERANCE_M)
                near = footprint_distance(_nearest_match(scene, leg.goal_xy, target), leg.goal_xy)
                # lexicographic: any credit outweighs every reached bonus, which outweighs any distance (< 1 m)
                cost[i, j] = -100.0 - 10.0 * reached + min(float(near), 1.0)
                serves[i, j] = True
    out: list[LegTrack | None] = [None] * len(targets)
    for i, j in zip(*linear_sum_assignment(cost)):
        if serves[i, j]:
            out[i] = legs[j]
    return out


def judge_request(scene, targets: list[str], legs: list[LegTrack], *, land: bool = False, collided: bool = False,
                  failsafe: bool = False, final_state: np.ndarray | None = None,
                  ordered: bool = True) -> RequestVerdict:
    """Did the request do what the scenario expects? ``targets``: expected object ids or categories, in the
    paper's order; ``ordered``: the instruction states that order, so a different one fails (otherwise the
    order is only reported in ``order_ok``); ``final_state``: the plant's true (13,) state (for ``land``)."""
    reasons: list[str] = []
    verdicts: list[TargetVerdict] = []
    for target, leg in zip(targets, assign_legs(scene, targets, legs)):
        v = TargetVerdict(target=target)
        if leg is not None:
            obj = _nearest_match(scene, leg.goal_xy, target)
            dist = _leg_distances(leg)
            v = TargetVerdict(target=target, object_id=obj.id if obj is not None else None, leg=leg.index,
                              view=leg.view, reached=bool(len(dist) and dist.min() <= REACH_TOLERANCE_M),
                              min_distance_m=round(float(dist.min()), 3) if len(dist) else None)
        if v.leg is None:
            reasons.append(f"{target}: no leg went to it")
        elif not v.reached:
            reasons.append(f"{target}: not reached (closest {v.min_distance_m} m to the leg goal)"
                           if v.min_distance_m is not None else f"{target}: its leg was not flown")
        verdicts.append(v)
    order = [v.leg for v in verdicts if v.leg is not None]
    order_ok = order == sorted(order)
    if ordered and not order_ok:
        reasons.append(f"wrong order: legs {order} for {targets}")
    landed_ok = None
    if land:
        landed_ok = False
        if final_state is not None:
            x = np.asarray(final_state, float)
            pads = [o for o in scene.objects if _matches(o, targets[-1])]
            on_pad = any(bool(o.contains_xy(x[None, :2])[0]) for o in pads)
            landed_ok = bool(x[2] < LANDED_Z_M and on_pad)
            if not landed_ok:
                reasons.append(f"not landed on {targets[-1]} (ends at {np.round(x[:3], 2).tolist()})")
        else:
            reasons.append("no final state to check the landing")
    if collided:
        reasons.append("collision")
    if failsafe:
        reasons.append("a failsafe ended a flight")
    success = not reasons
    return RequestVerdict(success=success, reasons=reasons, targets=verdicts, order_ok=order_ok, landed_ok=landed_ok,
                          success_any_order=not [r for r in reasons if not r.startswith("wrong order")])


def judge_absent(verdict: RequestVerdict, absent: list[str], reply: str, legs: list[LegTrack]) -> bool:
    """Targets named but not in the scene (``absent``): correct is no plan leg beyond those serving the expected
    targets, and a reply that names each absent one and advises what to try. Adds the reasons to ``verdict``
    (and fails it); True when the refusal was correct."""
    served = {tv.leg for tv in verdict.targets if tv.leg is not None}
    reasons = [f"planned a leg (goal {np.round(leg.goal_xy, 2).tolist()}) for a target that is not there"
               for leg in legs if leg.index not in served]
    said = reply.lower()
    reasons += [f"reply does not say {name!r} was not found" for name in absent if name.lower() not in said]
    if not ADVICE_RE.search(reply):
        reasons.append("refusal gives no advice")
    verdict.reasons += reasons
    if reasons:
        verdict.success = verdict.success_any_order = False
    return not reasons


# ---- observers around the stack --------------------------------------------------------------------------------
@dataclass
class Flight:
    """One ``fly_path`` call: waypoints (M, 3); the link's FlightResult; the plant's truth at each link state."""

    wall_start: float
    waypoints: np.ndarray
    result: Any = None
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    x: np.ndarray = field(default_factory=lambda: np.zeros((0, 13)))


class JudgingDrone:
    """Wraps the ``DroneClient`` the tools fly with: records every flight with the plant's true states (for
    judging only; the tools and monitor still see the link's tracked states) and the wall time of the first
    path reference sent (``send_path``) for a leg (turns in place do not count: they are looking, not flying
    the plan)."""

    def __init__(self, client: Any, true_state) -> None:
        self._client = client
        self._true_state = true_state
        self.flights: list[Flight] = []
        self.first_send: float | None = None
        self._turning = False
        inner_send = client.send_path

        def send_path(*a, **kw):  # fly_path calls self.send_path: an instance attribute takes precedence
            if self.first_send is None and not self._turning:
                self.first_send = time.perf_counter()
            return inner_send(*a, **kw)
        client.send_path = send_path

    def __getattr__(self, name: str) -> Any:
        return getattr(self._client, name)

    def reset_marks(self) -> None:
        self.first_send = None

    def fly_path(self, waypoints, *, timeout_s: float, monitor=None, on_state=None, **kw):
        flight = Flight(wall_start=time.perf_counter(), waypoints=np.asarray(waypoints, float))
        ts: list[float] = []
        xs: list[np.ndarray] = []

        def record(st, _cb=on_state):
            x = self._true_state()
            if x is not None:
                ts.append(float(st.t))
                xs.append(np.array(x, float))
            if _cb is not None:
                _cb(st)
        self.flights.append(flight)
        self._turning = is_turn(flight)
        try:
            res = self._client.fly_path(waypoints, timeout_s=timeout_s, monitor=monitor, on_state=record, **kw)
        finally:
            self._turning = False
        flight.result = res
        flight.t = np.array(ts)
        flight.x = np.array(xs).reshape(-1, 13)
        return res


def is_turn(f: Flight) -> bool:
    """A turn in place (``tools.navigation.flight``: a two-point path of ``NUDGE_M``), not a leg of the mission."""
    from tools.navigation.flight import NUDGE_M

    w = np.asarray(f.waypoints, float)
    return len(w) == 2 and float(np.linalg.norm(w[1, :2] - w[0, :2])) <= NUDGE_M * 1.01


HOP_END_M = 0.3  # a flight whose path ends farther than this from every leg goal is a hop to a handover point


def assign_flights(tracks: list[LegTrack], flights: list[Flight]) -> None:
    """Fill each leg's true track from the flights. Legs fly in order and a stall replan adds a flight to the same
    leg, so a flight that ends at the current leg's goal is that leg's. A flight that ends at no leg goal (a hop
    to a handover or relay point, ``tools.navigation.legs.handover_point``) belongs to the leg of the next flight
    that does, unless it failed (the leg ended there, short of its goal). One that ends at a later leg's goal
    moves on to that leg only once the current leg's flying is over (a flight reached its goal, or failed): before
    that it is a hop of the current leg, whose relay point can lie near a later leg's goal (generated trial 137:
    0.18 m away, and the leg it served was judged not flown). Turns in place (looking for a target, facing an FPV
    leg's goal) belong to no leg."""
    cur, over = 0, False
    per_leg: dict[int, list[Flight]] = {}
    hops: list[Flight] = []
    for f in flights:
        if tracks and len(f.waypoints) and not is_turn(f):
            end = f.waypoints[-1, :2]
            dist = {j: float(np.hypot(*(end - tracks[j].goal_xy))) for j in range(cur, len(tracks))}
            at = {j: d for j, d in dist.items() if d <= HOP_END_M}
            if cur not in at and not (at and over):
                hops.append(f)
                if getattr(f.result, "status", "reached") != "reached":  # the leg ends here, short of its goal
                    per_leg.setdefault(cur, []).extend(hops)
                    hops, over = [], True
                continue
            cur = min(at, key=at.get) if over else cur  # the nearest goal, once the current leg may be over
            per_leg.setdefault(cur, []).extend(hops + [f])
            hops, over = [], True
    for i, tr in enumerate(tracks):
        fl = [f for f in per_leg.get(i, []) if len(f.x)]
        if fl:
            tr.t = np.concatenate([f.t for f in fl])
            tr.xy = np.concatenate([f.x[:, :2] for f in fl])


VEHICLES = ("sim", "betaflight-sitl")


def start_drone(scene, start, yaw: float, seed: int, vehicle: str = "sim"):
    """The trial's drone at its start heading: ``sim`` = NMPC thrusts into the plant on the simulated clock (the
    fast path); ``betaflight-sitl`` = the onboard node through Betaflight SITL, its own flight sim, wall clock."""
    from drone_link.simulated import drones as sim_drone

    if vehicle == "betaflight-sitl":
        return sim_drone.start_sitl_drone(scene, tuple(start), seed=seed, start_yaw=float(yaw))
    return sim_drone.start_sim_drone(scene, tuple(start), clock="sim", seed=seed, start_yaw=float(yaw))


class SharedParts:
    """Detector and planners loaded once and handed to every trial's context (loading is seconds each)."""

    def __init__(self, config) -> None:
        self.config = config
        self._detector = None
        self._planners: dict[str, Any] = {}

    def detector(self):
        if self._detector is None:
            from tools.detection import make_detector

            self._detector = make_detector(self.config)
        return self._detector

    def planner(self, name: str):
        if name not in self._planners:
            from planners import load_planner

            self._planners[name] = load_planner(name)
        return self._planners[name]


# ---- one trial -------------------------------------------------------------------------------------------------
async def run_trial(scenario, index: int, *, agent_factory, agent_name: str, shared: SharedParts,
                    settings, vehicle: str = "sim") -> dict[str, Any]:
    """All requests of trial ``index`` in one conversation; returns the trial record (JSON-able)."""
    from mcp import Client

    from bench.oracle import oracle_for_targets
    from control.quadrotor import yaw_of
    from server.agents.base import ToolSession
    from server.mcp_server import build_mcp_server
    from server.tool_runtime import ToolRuntime
    from sim.world import SimWorld, drone_marker, quat_to_R
    from tools.context import ObstacleMap, ToolContext
    from tools.registry import TOOLS

    wall0 = time.perf_counter()
    trial = scenario.trial(index)
    scene = trial.scene
    start = np.asarray(trial.drone_start, float)
    handle = start_drone(scene, start, trial.drone_yaw, trial.seed, vehicle)
    sitl = getattr(handle, "flight_sim", None)
    try:
        sitl_start_ups = sitl.truth()["sitl_start_ups"] if sitl is not None else None
        drone = JudgingDrone(handle.client, handle.true_state)
        world = SimWorld(scene, seed=trial.seed)
        ctx = ToolContext(source=world, drone=drone, arena=scene.arena, obstacle_map=ObstacleMap.from_scene(scene),
                          config=shared.config, detector=shared.detector(), planner_loader=shared.planner,
                          on_close=handle.stop, scene=scene)
        runtime = ToolRuntime(TOOLS, ctx, workers=settings.workers, drone_id=settings.drone_id,
                              allow_real_vehicle=False)
    except BaseException:
        handle.stop()
        raise
    server = build_mcp_server(runtime, max_image_bytes=settings.max_image_bytes)
    agent = agent_factory(agent_name)
    requests: list[dict[str, Any]] = []
    history: list[Any] = []
    try:
        async with Client(server) as client:
            for req in scenario.requests:
                expected_ids = [o.id for t in req.targets for o in scene.objects if _matches(o, t)]

                def oracle_at(x, _ids=expected_ids, _land=req.land):
                    """The visibility oracle's verdicts for the drone in state ``x``."""
                    p, q = np.asarray(x[:3], float).copy(), x[6:10]
                    if p[2] < 0.1:  # observe() takes off in place before looking: judge views from that hover
                        p[2] = float((handle.client.onboard_info() or {}).get("takeoff_altitude", 1.0))
                    fcam = world.fpv_camera_at(p, yaw_of(q), body_R=quat_to_R(q))
                    return oracle_for_targets(scene, world.top_camera, fcam, p[:2], _ids,
                                              fpv_range_m=shared.config.fpv_range_m, selection=_land,
                                              top_extra=(drone_marker(p, yaw_of(q)),))

                oracle = oracle_at(np.asarray(handle.true_state(), float))
                n_flights = len(drone.flights)
                collided_before = bool(handle.collided)  # the plant's contact flag may latch for the trial
                drone.reset_marks()
                tools_seen: list[dict[str, Any]] = []

                def sink(kind: str, data: dict[str, Any], _seen=tools_seen) -> None:
                    if kind == "tool_result":
                        # the drone's state when select_views answered: what the agent chose the view from
                        state = np.asarray(handle.true_state(), float) if data["name"] == "select_views" else None
                        _seen.append({"name": data["name"], "is_error": data["is_error"],
                                      "duration_s": data.get("duration_s"), "result": data.get("result"),
                                      "state": state})

                t0 = time.perf_counter()
                outcome = await agent.run(req.instruction, ToolSession(client, sink), history=history)
                wall_req = time.perf_counter() - t0
                history = outcome.history
                flights = drone.flights[n_flights:]
                # the oracle again where the agent last asked select_views about each target (after its turns):
                # once per such call (each renders both views), not per category
                last_call: dict[str, int] = {}
                for k, call in enumerate(tools_seen):
                    if call["name"] == "select_views" and call["result"]:
                        for tv in call["result"].get("targets", []):
                            if tv.get("matched_category"):
                                last_call[tv["matched_category"]] = k
                oracle_final = {}
                for k in set(last_call.values()):
                    cats = {c for c, j in last_call.items() if j == k}
                    oracle_final.update({v.target: v for v in oracle_at(tools_seen[k]["state"])
                                         if scene.object(v.target).category in cats})
                requests.append(_request_record(scene, req, outcome, flights, oracle, tools_seen, t0, wall_req,
                                                drone.first_send, handle, collided_before, oracle_final))
    finally:
        runtime.close()
        await asyncio.to_thread(ctx.close)
    success = all(r["success"] for r in requests)
    return {"trial": index, "seed": trial.seed, "success": success,
            "success_any_order": all(r["success_any_order"] for r in requests), "requests": requests,
            "wall_s": round(time.perf_counter() - wall0, 2),
            **({"sitl_start_ups": sitl_start_ups} if sitl_start_ups is not None else {})}


def _request_record(scene, req, outcome, flights: list[Flight], oracle, tools_seen, t0: float, wall_req: float,
                    first_send: float | None, handle, collided_before: bool = False,
                    oracle_final: dict | None = None) -> dict[str, Any]:
    """One request's record. ``oracle``: the visibility oracle's verdicts at the request's start;
    ``oracle_final``: object id -> its verdict where the agent last asked ``select_views`` about it (after the
    turns it took to look), which view agreement is judged against (falling back to the start's)."""
    plan_legs = (outcome.plan or {}).get("legs", []) if outcome.plan else []
    result_legs = (outcome.result or {}).get("legs", []) if outcome.result else []
    goals = [np.asarray(leg["goal_world"], float)[:2] for leg in plan_legs]
    tracks = [LegTrack(index=int(leg["index"]), target=str(leg["target"]), view=str(leg["view"]), goal_xy=g)
              for leg, g in zip(plan_legs, goals)]
    assign_flights(tracks, flights)
    collided = (bool(handle.collided) and not collided_before) or any(bool(getattr(f.result, "collided", False)) for f in flights)
    failsafe_flights = sum(getattr(f.result, "status", "") == "failsafe" for f in flights)
    final = handle.true_state()
    verdict = judge_request(scene, list(req.targets), tracks, land=req.land, ordered=req.ordered, collided=collided,
                            failsafe=failsafe_flights > 0, final_state=final)
    refusal_ok = judge_absent(verdict, list(req.absent), outcome.reply or "", tracks) if req.absent else None
    # an agent that reports the absent targets as not found did what was asked
    expected_error = bool(req.absent) and (outcome.error or "").startswith("not found")
    if outcome.error and verdict.success and not expected_error:
        verdict.reasons.append(f"agent: {outcome.error}")
        verdict.success = verdict.success_any_order = False
    if not verdict.success and outcome.error and not expected_error and not any(r.startswith("agent:") for r in verdict.reasons):
        verdict.reasons.append(f"agent: {outcome.error[:200]}")
    # view agreement: the view of the leg that went to the target vs the oracle's choice
    at_start = {v.target: v for v in oracle}
    by_obj = {**at_start, **(oracle_final or {})}
    recommended: dict[str, str | None] = {}  # category -> select_views' recommendation (last call wins)
    for call in tools_seen:
        if call["name"] == "select_views" and call["result"]:
            for tv in call["result"].get("targets", []):
                if tv.get("matched_category"):
                    recommended[tv["matched_category"]] = tv.get("recommended_view")
    views = []
    for tv in verdict.targets:
        # the system's view: that of the leg that went to the target, else select_views' recommendation for it
        system, source = tv.view, "leg"
        if system is None:
            cats = {o.category for o in scene.objects if _matches(o, tv.target)}
            system = next((recommended[c] for c in cats if c in recommended), None)
            source = "select_views" if system is not None else "none"
        ids = [o.id for o in scene.objects if _matches(o, tv.target)]
        oid = tv.object_id if tv.object_id in at_start else ids[0] if len(ids) == 1 and ids[0] in at_start else None
        ov, ov0 = (by_obj[oid], at_start[oid]) if oid else (None, None)
        views.append({"target": tv.target, "object": tv.object_id, "system": system, "source": source,
                      "oracle": ov.view if ov else None, "oracle_reason": ov.reason if ov else "",
                      "agree": bool(ov is not None and system == ov.view and system is not None),
                      "agree_at_start": bool(ov0 is not None and system == ov0.view and system is not None)})
    xs = [f.x for f in flights if len(f.x)]
    path_len = float(sum(np.linalg.norm(np.diff(x[:, :3], axis=0), axis=1).sum() for x in xs if len(x) > 1))
    legs_flown = [leg for leg in result_legs if leg.get("status") != "skipped"]
    legs_fl = [f for f in flights if not is_turn(f)]  # flights of the plan's legs (not turns in place)
    return {
        "instruction": req.instruction, "success": verdict.success, "reasons": verdict.reasons,
        "success_any_order": verdict.success_any_order,
        "agent_success": bool(outcome.success), "reply": outcome.reply[:400],
        "absent": list(req.absent), "refusal_ok": refusal_ok,
        "targets": [vars(t) for t in verdict.targets], "order_ok": verdict.order_ok, "landed_ok": verdict.landed_ok,
        "views": views,
        "planning_latency_s": round(legs_fl[0].wall_start - t0, 3) if legs_fl else None,
        "first_reference_s": round(first_send - t0, 3) if first_send is not None and legs_fl else None,
        "turns": len(flights) - len(legs_fl),
        "wall_s": round(wall_req, 3),
        "flight_time_s": round(sum(float(getattr(f.result, "sim_s", 0.0)) for f in flights), 3),
        "path_length_m": round(path_len, 3),
        "replans": int(sum(int(leg.get("replans", 0)) for leg in result_legs)),
        "nmpc_escapes": int(sum(int(getattr(f.result, "replans", 0)) for f in flights)),
        "collided": collided,
        "contact": _contact_record(scene, handle) if collided else None,
        "failsafe_events": int(failsafe_flights + sum(int(getattr(f.result, "resumes", 0)) for f in flights)),
        "flight_statuses": [getattr(f.result, "status", "?") for f in flights],
        "plan_legs": [{"target": tr.target, "view": tr.view, "goal_xy": [round(float(v), 3) for v in tr.goal_xy],
                       "object_at_goal": getattr(object_at_goal(scene, tr.goal_xy), "id", None),
                       "min_distance_m": round(float(np.hypot(*(tr.xy - tr.goal_xy).T).min()), 3) if len(tr.xy)
                       else None} for tr in tracks],
        "legs": [{"target": leg["target"], "view": leg["view"], "planner": leg["planner"], "status": leg["status"],
                  "planner_success": bool(leg["planner_success"]), "fallback": leg.get("fallback"),
                  "replans": leg.get("replans", 0), "cause": leg.get("cause"),
                  "planner_message": leg.get("planner_message")} for leg in result_legs],
        "legs_flown": len(legs_flown),
        "legs_diffusion": sum(bool(leg["planner_success"]) and not leg.get("fallback") for leg in legs_flown),
        "legs_fallback": sum(bool(leg.get("fallback")) for leg in legs_flown),
        "fallback_causes": [fallback_cause(leg.get("planner_message")) for leg in legs_flown if leg.get("fallback")],
        "tool_calls": [(c["name"], c["is_error"], c["duration_s"]) for c in tools_seen],
        "oracle": [v.model_dump() for v in oracle],
    }


# ---- aggregation -----------------------------------------------------------------------------------------------
def _contact_record(scene, handle) -> dict[str, Any] | None:
    """Where the plant first touched something this trial (the vehicle's centre, the overlap) and the object whose
    footprint is nearest there (``object_at_goal``): what a collision verdict is about. None where the handle
    cannot say."""
    try:
        c = handle.first_contact()
    except Exception:  # noqa: BLE001 - a stopped flight sim: the verdict stands without the detail
        return None
    if not c:
        return None
    near = object_at_goal(scene, np.asarray(c["position"][:2], float))
    return {"t": round(float(c["t"]), 3), "kind": c["kind"], "depth_m": round(float(c["depth"]), 4),
            "position": [round(float(v), 3) for v in c["position"]],
            "nearest_object": getattr(near, "id", None)}


def _median(xs: list[float]) -> float | None:
    xs = [x for x in xs if x is not None]
    return round(statistics.median(xs), 3) if xs else None


def summarize(trials: list[dict[str, Any]]) -> dict[str, Any]:
    reqs = [r for t in trials for r in t["requests"]]
    views = [v for r in reqs for v in r["views"]]
    flown = sum(r["legs_flown"] for r in reqs)
    return {
        "trials": len(trials),
        "success_rate": round(sum(t["success"] for t in trials) / len(trials), 4) if trials else None,
        "success_rate_any_order": round(sum(t.get("success_any_order", False) for t in trials) / len(trials), 4)
        if trials else None,
        "request_success_rate": round(sum(r["success"] for r in reqs) / len(reqs), 4) if reqs else None,
        "view_agreement": round(sum(v["agree"] for v in views) / len(views), 4) if views else None,
        "view_agreement_at_start": round(sum(v.get("agree_at_start", v["agree"]) for v in views) / len(views), 4)
        if views else None,
        "planning_latency_s_median": _median([r["planning_latency_s"] for r in reqs]),
        "first_reference_s_median": _median([r["first_reference_s"] for r in reqs]),
        "flight_time_s_mean": round(float(np.mean([r["flight_time_s"] for r in reqs])), 2) if reqs else None,
        "path_length_m_mean": round(float(np.mean([r["path_length_m"] for r in reqs])), 3) if reqs else None,
        "replans": sum(r["replans"] for r in reqs),
        "turns": sum(r.get("turns", 0) for r in reqs),  # look_towards / face-the-goal turns in place
        "nmpc_escapes": sum(r["nmpc_escapes"] for r in reqs),
        "collisions": sum(r["collided"] for r in reqs),
        "failsafe_events": sum(r["failsafe_events"] for r in reqs),
        "legs_flown": flown,
        "legs_diffusion": sum(r["legs_diffusion"] for r in reqs),
        "legs_fallback": sum(r["legs_fallback"] for r in reqs),
        "fallback_causes": _counts(c for r in reqs for c in r.get("fallback_causes", [])),
        "trajectory_generation_rate": round(sum(r["legs_diffusion"] for r in reqs) / flown, 4) if flown else None,
        "requests_without_flight": sum(r["legs_flown"] == 0 for r in reqs),
        "wall_s_per_trial_mean": round(float(np.mean([t["wall_s"] for t in trials])), 2) if trials else None,
        "failure_reasons": _reason_counts(reqs),
    }


def fallback_cause(message: str | None) -> str:
    """The kind of reason a leg flew the A* fallback: the planner's message up to its details."""
    from tools.navigation.legs import first_clause

    if not message:
        return "unknown"
    return first_clause(message).split(":")[0].strip()[:80]


def _counts(items) -> dict[str, int]:
    """Occurrences of each item, most frequent first (ties in first-seen order)."""
    return dict(Counter(items).most_common())


def _reason_counts(reqs: list[dict[str, Any]]) -> dict[str, int]:
    return _counts(why.split(" (")[0][:90] for r in reqs for why in r["reasons"])


def _trial_parts():
    """(settings, agent factory, loaded parts) a process runs trials with: this one's, or a --workers process's."""
    from server.missions import default_agent_factory
    from server.settings import get_settings
    from tools.context import ToolConfig

    settings = get_settings()
    cfg = ToolConfig(detector=settings.detector_backend, allow_download=settings.allow_downloads,
                     **({"grounding_dino_model": str(settings.detector_model_dir)}
                        if settings.detector_model_dir else {}))
    return settings, default_agent_factory(settings), SharedParts(cfg)


def _trial_record(scenario, index: int, **kw) -> dict[str, Any]:
    """One trial's record; a trial that raises is a failed trial, not a lost benchmark."""
    try:
        return asyncio.run(run_trial(scenario, index, **kw))
    except Exception as exc:  # noqa: BLE001
        return {"trial": index, "seed": scenario.trial(index).seed, "success": False, "requests": [], "wall_s": None,
                "error": f"{type(exc).__name__}: {exc}"}


_WORKER: dict[str, Any] = {}  # per worker process of --workers: settings, agent factory, loaded parts


def _worker_init() -> None:
    import logging

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    settings, factory, shared = _trial_parts()
    _WORKER.update(settings=settings, factory=factory, shared=shared)


def _worker_trial(source: str, index: int, agent: str, vehicle: str) -> dict[str, Any]:
    from sim.scenario import load_scenario

    w = _WORKER
    return _trial_record(load_scenario(source), index, agent_factory=w["factory"], agent_name=agent,
                         shared=w["shared"], settings=w["settings"], vehicle=vehicle)


# ---- CLI -------------------------------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--file", nargs="+", default=None, metavar="F",
                        help="scenario names or YAML files (default: the four of the paper)")
    parser.add_argument("--trials", type=int, default=DEFAULT_TRIALS, help="trials per scenario (default %(default)s)")
    parser.add_argument("--first-trial", type=int, default=0,
                        help="index of the first trial (default 0); with --random, of the first generated scenario "
                             "(a shard of a long run)")
    parser.add_argument("--json", type=Path, default=None,
                        help="result file (default: results/scenarios.json, with --random scenarios_random.json)")
    parser.add_argument("--random", type=int, default=0, metavar="N",
                        help="N procedurally generated scenarios (sim.random_scenarios) instead of the paper's four")
    parser.add_argument("--seed", type=int, default=0, help="family of the --random scenarios (default 0)")
    parser.add_argument("--png", type=Path, default=None, help="bar chart (default: beside --json)")
    parser.add_argument("--agent", choices=["offline", "claude"], default="offline", help="agent under test")
    parser.add_argument("--vehicle", choices=VEHICLES, default="sim",
                        help="sim: NMPC thrusts into the plant, simulated clock (default, fast); betaflight-sitl: "
                             "through Betaflight 4.6 SITL, a flight sim per trial, real time (~1 min a trial)")
    parser.add_argument("--resume", action="store_true",
                        help="reuse the trials already in the checkpoint (<json>.partial.jsonl) of an interrupted run")
    parser.add_argument("--workers", type=int, default=0,
                        help="trials run side by side in this many processes (default 0 = one per core, at most "
                             "4, for the paper's scenarios on the simulated vehicle; else 1). Each trial keeps its "
                             "own simulated clock; wall_s is the run's, trial_wall_s_sum the trials' own")


def run(args: argparse.Namespace) -> int:
    import logging

    from tqdm import tqdm

    from sim.scenario import ScenarioError, load_scenario

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    if args.random and args.vehicle != "sim":
        print("error: --random runs on the simulated vehicle only; drop --vehicle or --random", file=sys.stderr)
        return 2
    args.json = args.json or RESULTS_DIR / ("scenarios_random.json" if args.random else
                                            f"scenarios{'' if args.vehicle == 'sim' else '_betaflight_sitl'}.json")
    if args.trials < 1:
        print("error: --trials must be >= 1", file=sys.stderr)
        return 2
    parallel_ok = args.vehicle == "sim" and not args.random
    if args.workers == 0:
        args.workers = min(os.cpu_count() or 1, 4) if parallel_ok else 1
    if args.workers < 1 or (args.workers > 1 and not parallel_ok):
        print("error: --workers must be >= 1, and above 1 only for the paper's scenarios on the simulated vehicle "
              "(SITL trials share its ports; shard a --random run with --first-trial instead)", file=sys.stderr)
        return 2
    try:
        scenarios = [load_scenario(f) for f in (args.file or DEFAULT_FILES)]
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    settings, factory, shared = _trial_parts()
    try:
        factory(args.agent)
    except Exception as exc:  # AgentUnavailable: no API key for Claude
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.random:
        from bench.random_scenarios import run_random

        return run_random(args, agent_factory=factory, shared=shared, settings=settings)
    wall0 = time.perf_counter()
    per: dict[str, list[dict[str, Any]]] = {s.name: [] for s in scenarios}
    checkpoint = args.json.with_suffix(".partial.jsonl")
    done = _load_checkpoint(checkpoint, args.agent) if args.resume else {}
    if not args.resume:
        checkpoint.unlink(missing_ok=True)
    checkpoint.parent.mkdir(parents=True, exist_ok=True)
    jobs = [(k, i) for k, s in enumerate(scenarios) for i in range(args.first_trial, args.first_trial + args.trials)]
    for k, i in jobs:
        if (scenarios[k].name, i) in done:
            per[scenarios[k].name].append(done[(scenarios[k].name, i)])
    todo = [(k, i) for k, i in jobs if (scenarios[k].name, i) not in done]
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="scenario trials", unit="trial", file=sys.stderr)

    def finished(k: int, rec: dict[str, Any]) -> None:
        s = scenarios[k]
        per[s.name].append(rec)
        with checkpoint.open("a", encoding="utf-8") as f:
            f.write(json.dumps({"scenario": s.name, "agent": args.agent, "record": rec}, default=_json_default) + "\n")
        bar.set_postfix_str(f"{s.name} #{rec['trial']}")
        bar.update()

    if args.workers == 1:
        for k, i in todo:
            finished(k, _trial_record(scenarios[k], i, agent_factory=factory, agent_name=args.agent, shared=shared,
                                      settings=settings, vehicle=args.vehicle))
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        sources = [str(f) for f in (args.file or DEFAULT_FILES)]
        # spawn: a fresh interpreter per worker (no zenoh session or thread forked half-way)
        with ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn"),
                                 initializer=_worker_init) as pool:
            futures = {pool.submit(_worker_trial, sources[k], i, args.agent, args.vehicle): k for k, i in todo}
            for fut in as_completed(futures):
                finished(futures[fut], fut.result())
    bar.close()
    for ts in per.values():
        ts.sort(key=lambda r: r["trial"])
    wall = time.perf_counter() - wall0
    if done:  # the wall time of an interrupted run is the sum of its trials
        wall = sum(t["wall_s"] or 0.0 for ts in per.values() for t in ts)
    return write_report(_report(scenarios, per, wall, args), args, checkpoint, plot=_plot, table=_table)


def write_report(report: dict, args, checkpoint: Path, *, plot, table) -> int:
    """The finished run: the JSON (``args.json``), its plot (``args.png`` or beside the JSON), the checkpoint
    removed, the table printed."""
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2, default=_json_default), encoding="utf-8")
    png = args.png or args.json.with_suffix(".png")
    plot(report, png)
    checkpoint.unlink(missing_ok=True)
    print(table(report))
    print(f"json: {args.json}   png: {png}")
    return 0


def checkpoint_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of an interrupted run's checkpoint (JSON lines); a line the interruption cut is skipped."""
    rows = []
    if path.exists():
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return rows


def _load_checkpoint(path: Path, agent: str) -> dict[tuple[str, int], dict[str, Any]]:
    return {(row["scenario"], int(row["record"]["trial"])): row["record"]
            for row in checkpoint_rows(path) if row.get("agent") == agent}


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _report(scenarios, per: dict[str, list[dict[str, Any]]], wall: float, args) -> dict[str, Any]:
    all_trials = [t for ts in per.values() for t in ts]
    overall = summarize([t for t in all_trials if t["requests"]] or [])
    errors = sum(1 for t in all_trials if not t["requests"])
    metrics = {"success_rate": round(sum(t["success"] for t in all_trials) / len(all_trials), 4)}
    for s in scenarios:
        ts = per[s.name]
        metrics[f"success_rate_{s.name}"] = round(sum(t["success"] for t in ts) / len(ts), 4)
    metrics.update({k: overall.get(k) for k in ("success_rate_any_order", "planning_latency_s_median", "collisions",
                                                 "trajectory_generation_rate", "view_agreement", "legs_flown",
                                                 "failsafe_events")})
    metrics["wall_s"] = round(wall, 1)
    metrics["trial_wall_s_sum"] = round(sum(t["wall_s"] or 0.0 for t in all_trials), 1)  # = wall_s at --workers 1
    vehicle = getattr(args, "vehicle", "sim")
    if vehicle != "sim":  # SITL processes restarted by the flight sim's start-up check (docs/fc.md)
        metrics["sitl_restarts"] = sum(t.get("sitl_start_ups", 1) - 1 for t in all_trials)
    paper = {s.name: s.paper_success_rate for s in scenarios}
    known = [p for p in paper.values() if p is not None]
    return {
        "benchmark": "scenarios", "agent": args.agent, "trials_per_scenario": args.trials,
        "first_trial": args.first_trial, "workers": getattr(args, "workers", 1), "vehicle": vehicle,
        "clock": "sim" if vehicle == "sim" else "wall",
        "metrics": metrics,
        "paper": {"success_rate": round(sum(known) / len(known), 4) if known else None,
                  **{f"success_rate_{k}": v for k, v in paper.items()}},
        "overall": dict(overall, trials_crashed=errors),
        "scenarios": {s.name: {"title": s.title, "paper_success_rate": s.paper_success_rate,
                               "summary": summarize([t for t in per[s.name] if t["requests"]]),
                               "success_rate": metrics[f"success_rate_{s.name}"],
                               "trials_crashed": sum(1 for t in per[s.name] if not t["requests"]),
                               "trials": per[s.name]} for s in scenarios},
    }


def _fmt(v: Any, pct: bool = False) -> str:
    if v is None:
        return "-"
    return f"{100 * v:.0f} %" if pct else (f"{v:.2f}" if isinstance(v, float) else str(v))


def _clock_words(report: dict[str, Any]) -> str:
    return "simulated clock" if report.get("clock", "sim") == "sim" else "real time"


def _table(report: dict[str, Any]) -> str:
    head = (f"{'scenario':<11}{'ours':>7}{'paper':>7}{'anyord':>7}{'views':>7}{'lat[s]':>8}{'flight[s]':>10}"
            f"{'path[m]':>9}{'replan':>7}{'coll':>5}{'fsafe':>6}{'diff/legs':>10}{'A*':>4}{'wall/tr':>8}")
    title = (f"bench scenarios: agent {report['agent']}, {report['trials_per_scenario']} trials per scenario, "
             f"vehicle {report.get('vehicle', 'sim')}, {_clock_words(report)}")
    lines = [title, head, "-" * len(head)]
    for name, s in report["scenarios"].items():
        m = s["summary"]
        lines.append(f"{name:<11}{_fmt(s['success_rate'], True):>7}{_fmt(s['paper_success_rate'], True):>7}"
                     f"{_fmt(m.get('success_rate_any_order'), True):>7}"
                     f"{_fmt(m.get('view_agreement'), True):>7}{_fmt(m.get('planning_latency_s_median')):>8}"
                     f"{_fmt(m.get('flight_time_s_mean')):>10}{_fmt(m.get('path_length_m_mean')):>9}"
                     f"{_fmt(m.get('replans')):>7}{_fmt(m.get('collisions')):>5}{_fmt(m.get('failsafe_events')):>6}"
                     f"{str(m.get('legs_diffusion', 0)) + '/' + str(m.get('legs_flown', 0)):>10}"
                     f"{_fmt(m.get('legs_fallback')):>4}{_fmt(m.get('wall_s_per_trial_mean')):>8}")
    o, mt = report["overall"], report["metrics"]
    lines.append("-" * len(head))
    lines.append(f"{'overall':<11}{_fmt(mt['success_rate'], True):>7}{_fmt(report['paper']['success_rate'], True):>7}"
                 f"{_fmt(o.get('success_rate_any_order'), True):>7}"
                 f"{_fmt(o.get('view_agreement'), True):>7}{_fmt(o.get('planning_latency_s_median')):>8}"
                 f"{_fmt(o.get('flight_time_s_mean')):>10}{_fmt(o.get('path_length_m_mean')):>9}"
                 f"{_fmt(o.get('replans')):>7}{_fmt(o.get('collisions')):>5}{_fmt(o.get('failsafe_events')):>6}"
                 f"{str(o.get('legs_diffusion', 0)) + '/' + str(o.get('legs_flown', 0)):>10}"
                 f"{_fmt(o.get('legs_fallback')):>4}{_fmt(o.get('wall_s_per_trial_mean')):>8}")
    lines.append(f"trajectory generation (diffusion, no fallback): {_fmt(mt['trajectory_generation_rate'], True)}; "
                 f"wall {mt['wall_s']} s")
    for name, s in report["scenarios"].items():
        reasons = s["summary"].get("failure_reasons") or {}
        if reasons:
            lines.append(f"{name} failures: " + "; ".join(f"{k} x{v}" for k, v in list(reasons.items())[:5]))
    causes = report.get("overall", {}).get("fallback_causes") or {}
    if causes:
        lines.append("A* fallback causes: " + "; ".join(f"{k} x{v}" for k, v in list(causes.items())[:6]))
    return "\n".join(lines)


def _plot(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(report["scenarios"]) + ["overall"]
    ours = [report["scenarios"][n]["success_rate"] for n in names[:-1]] + [report["metrics"]["success_rate"]]
    paper = [report["scenarios"][n]["paper_success_rate"] for n in names[:-1]] + [report["paper"]["success_rate"]]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(7, 3.6), dpi=120)
    for dx, vals, label, color in ((-0.2, ours, f"ours ({report['agent']} agent)", "#2b7bba"),
                                   (0.2, paper, "paper", "#bbbbbb")):
        bars = ax.bar(x + dx, [100 * (v or 0) for v in vals], 0.4, label=label, color=color)
        ax.bar_label(bars, labels=["-" if v is None else f"{100 * v:.0f}" for v in vals], fontsize=8)
    ax.set_xticks(x, names)
    ax.set_ylabel("success rate [%]")
    ax.set_ylim(0, 122)
    ax.set_title(f"Scenarios: {report['trials_per_scenario']} trials each, vehicle {report.get('vehicle', 'sim')}, "
                 f"{_clock_words(report)}")
    ax.legend(loc="upper center", ncol=2, frameon=False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
