"""A fleet mission: the targets of one instruction shared among several drones, flown at the same time.

The offline agent's way (the Claude agent's prompt asks for the same): locate every target once in the top view
(observed through the first drone's tools where it stands: the top camera shows the whole arena), assign the
targets to the drones so that the longest flight is as short as possible (``assign_targets``), and let each drone
fly its share as a mission of its own (the single-drone flow, grounding again in its own views), all at once. A
target no view located goes to the drone with the shortest route: it looks for it itself. Only plain navigation
requests are split; one with an order ("first ..., then ...") or a landing keeps its meaning on one drone.
"""

from __future__ import annotations

import asyncio
import itertools
import math
from collections.abc import Awaitable, Callable
from typing import Any

from server.agents.base import AgentOutcome, ToolSession, concatenated
from server.agents.parsing import InstructionError, ParsedInstruction, parse_instruction
from tools.navigation.sky import WAITED_FOR_AIRSPACE

XY = tuple[float, float]
MAX_EXHAUSTIVE_ASSIGNMENTS = 50_000  # drones ** targets tried exactly; beyond, the greedy assignment


def route_length(start: XY, points: list[XY]) -> float:
    """The shortest straight-line route from ``start`` through ``points`` (any order) [m]."""
    if not points:
        return 0.0
    best = math.inf
    for order in itertools.permutations(points) if len(points) <= 6 else [tuple(points)]:
        length, here = 0.0, start
        for p in order:
            length += math.dist(here, p)
            here = p
        best = min(best, length)
    return best


def assign_targets(drones: dict[str, XY], targets: dict[str, XY]) -> dict[str, list[str]]:
    """Targets (name -> floor point) per drone (id -> position) minimising the longest route, then the total
    length; every drone appears, possibly with no target. Exhaustive for small fleets, greedy beyond."""
    ids, names = list(drones), list(targets)
    if not ids:
        raise ValueError("no drone to assign targets to: every drone's position is unknown")
    if not names:
        return {d: [] for d in ids}
    if len(ids) ** len(names) > MAX_EXHAUSTIVE_ASSIGNMENTS:
        return _greedy(drones, targets)
    best, best_key = None, (math.inf, math.inf)
    for owners in itertools.product(range(len(ids)), repeat=len(names)):
        lengths = [route_length(drones[d], [targets[n] for n, o in zip(names, owners) if o == k])
                   for k, d in enumerate(ids)]
        key = (round(max(lengths), 6), round(sum(lengths), 6))
        if key < best_key:
            best, best_key = owners, key
    assert best is not None
    return {d: [n for n, o in zip(names, best) if o == k] for k, d in enumerate(ids)}


def _greedy(drones: dict[str, XY], targets: dict[str, XY]) -> dict[str, list[str]]:
    """Each target, farthest from every drone first, to the drone whose route it lengthens least."""
    out: dict[str, list[str]] = {d: [] for d in drones}
    order = sorted(targets, key=lambda n: -min(math.dist(targets[n], p) for p in drones.values()))
    for n in order:
        def cost(d: str, n: str = n) -> float:
            return route_length(drones[d], [targets[m] for m in out[d]] + [targets[n]])
        out[min(drones, key=cost)].append(n)
    return out


def share_instruction(targets: list[str]) -> str:
    """The instruction a drone gets for its share: "find the A, the B and the C"."""
    named = [f"the {t}" for t in targets]
    return "find " + (named[0] if len(named) == 1 else ", ".join(named[:-1]) + " and " + named[-1])


def splittable(parsed: ParsedInstruction) -> bool:
    """Whether the targets of a request may be shared among drones: a plain navigation request (an order or a
    landing keeps its meaning on one drone)."""
    return parsed.task == "navigate" and not parsed.ordered and not parsed.then_land


Runner = Callable[[str, ToolSession], Awaitable[AgentOutcome]]


class FleetSplit:
    """Runs one instruction on the drones of ``session`` (``session.drones``, two or more), each share through
    ``run_share(instruction, drone_session)``: the single-drone agent."""

    def __init__(self, run_share: Runner) -> None:
        self.run_share = run_share

    async def run(self, instruction: str, session: ToolSession) -> AgentOutcome:
        drones = session.drones
        try:
            parsed = parse_instruction(instruction)
        except InstructionError:
            parsed = None
        if parsed is None or not splittable(parsed):
            return await self._one(drones[0], instruction, session)  # its meaning needs one drone
        positions = await self._positions(session)
        if all(p is None for p in positions.values()):
            return await self._one(drones[0], instruction, session)  # nobody says where it is: nothing to share by
        located = await self._locate(parsed.targets, session.for_drone(drones[0]))
        shares = assign_targets({d: p for d, p in positions.items() if p is not None},
                                {t: xy for t, xy in located.items() if xy is not None})

        def known_route(d: str) -> float:
            return route_length(positions[d], [xy for t in shares[d] if (xy := located[t]) is not None])

        for target in (t for t, xy in located.items() if xy is None):  # it looks for it itself
            shares[min(shares, key=known_route)].append(target)
        session.on_event("fleet_assignment", {"shares": shares, "located": located})
        flying = {d: ts for d, ts in shares.items() if ts}
        async with asyncio.TaskGroup() as shares_flying:  # one share failing stops the others: no orphan flights
            tasks = {d: shares_flying.create_task(self._fly(d, ts, session)) for d, ts in flying.items()}
        results = {d: t.result() for d, t in tasks.items()}
        for d in drones:  # a drone with no share that is in the air anyway (a person flew it) must not hold airspace
            if d not in flying:
                await session.for_drone(d).call("return_home", {})
        # a share stopped by the sky (its drone kept waiting for another's airspace, or both waited for each other)
        # is flown again once every other drone is down: sequencing, where the arena is too tight to fly at once
        for d in [d for d, o in results.items() if not o.success and WAITED_FOR_AIRSPACE in (o.reply or "")]:
            session.on_event("fleet_retry", {"drone": d, "targets": flying[d]})
            results[d] = await self._fly(d, flying[d], session)
        return merge_outcomes(instruction, results, shares)

    async def _fly(self, drone: str, targets: list[str], session: ToolSession) -> AgentOutcome:
        """One drone's share, then that drone home and down: it holds no airspace the others still need."""
        share = session.for_drone(drone)
        out = await self.run_share(share_instruction(targets), share)
        await share.call("return_home", {})
        return out

    async def _one(self, drone: str, instruction: str, session: ToolSession) -> AgentOutcome:
        out = await self.run_share(instruction, session.for_drone(drone))
        return merge_outcomes(instruction, {drone: out}, {drone: list(out.targets)})

    @staticmethod
    async def _positions(session: ToolSession) -> dict[str, XY | None]:
        out: dict[str, XY | None] = {}
        for d in session.drones:
            st = await session.for_drone(d).call("get_drone_state", {})
            pos = (st.structured or {}).get("position") if not st.is_error else None
            out[d] = (float(pos[0]), float(pos[1])) if pos else None
        return out

    @staticmethod
    async def _locate(targets: list[str], lead: ToolSession) -> dict[str, XY | None]:
        """Each target's floor point as the top view grounds it (observed through the lead drone where it stands:
        taking off only to look would hold airspace that it may not fly in), or None."""
        await lead.call("observe", {"refresh": True, "hover_first": False})
        out: dict[str, XY | None] = {}
        for target in targets:
            g = await lead.call("ground", {"target": target, "view": "top"})
            cands = [] if g.is_error else (g.structured or {}).get("candidates") or []
            good = [c for c in cands if c.get("doubt") is None] or cands
            out[target] = (float(good[0]["world"][0]), float(good[0]["world"][1])) if good else None
        return out


def merge_outcomes(instruction: str, outcomes: dict[str, AgentOutcome],
                   shares: dict[str, list[str]]) -> AgentOutcome:
    """One outcome of the drones' shares: success when every share succeeded; the plan and the result list every
    drone's legs, each marked with its drone; the reply says which drone did what."""
    def marked(record: dict[str, Any] | None, drone: str) -> dict[str, Any]:
        rec = dict(record or {"legs": []})
        rec["legs"] = [dict(leg, drone=drone) for leg in rec.get("legs", [])]
        return rec

    plans = [marked(o.plan, d) for d, o in outcomes.items() if o.plan]
    results = [marked(o.result, d) for d, o in outcomes.items() if o.result]
    first = next(iter(outcomes.values()))
    out = AgentOutcome(agent=first.agent, instruction=instruction, success=all(o.success for o in outcomes.values()),
                       reply=" ".join(f"{d}: {o.reply}" for d, o in outcomes.items()),
                       targets=[t for o in outcomes.values() for t in o.targets],
                       plan=concatenated(plans) if plans else None,
                       result=dict(concatenated(results), drones=shares) if results else None,
                       groundings=[g for o in outcomes.values() for g in o.groundings],
                       trajectories=[t for o in outcomes.values() for t in o.trajectories],
                       observation=first.observation,
                       error="; ".join(f"{d}: {o.error}" for d, o in outcomes.items() if o.error) or None)
    if out.result is not None:
        # drones fly at once: the mission lasts as long as the longest share, not the sum
        out.result["duration_s"] = max(float((o.result or {}).get("duration_s") or 0.0) for o in outcomes.values())
    for o in outcomes.values():
        out.usage.iterations += o.usage.iterations
    out.history = [{"role": "user", "content": instruction}, {"role": "assistant", "content": out.reply}]
    return out
