"""The offline agent: deterministic, no LLM, the same tool calls in the same order as the Claude agent.

    observe -> select_views(targets) -> [look_towards -> select_views(target)] -> ground(target, view) per target
            -> [rank_candidates(landing site, least_cluttered) | rank_candidates(X, nearest_to Y)]
            -> plan_mission(legs, instruction) -> plan_trajectory(first leg) -> execute_mission(plan_id)
            [-> observe -> select_views(missing) -> ... -> plan_mission -> execute_mission]  (targets found late)

A target that neither view shows whole (cut off at the top image's border, or seen nowhere) and that no
motion-capture association pins down, or whose only detections sit on motion-capture objects of another
category (the box is on the wrong object), is looked for: the drone turns to face its cut-off sighting, else
the motion-capture object of its category (if one is tracked), or scans in 90-degree turns, up to
``MAX_LOOKS`` looks, with ``select_views`` after each (the paper's drawer, "primarily visible in the FPV
stream", is seen whole only once the drone faces it). View choice follows ``select_views``' recommendation; a
target not found in the recommended view is tried in the other view, then once more at the lower threshold 0.2
(plan_mission still checks its motion-capture association). If a target is still missing, the found ones
are flown first when the request allows it (a plain navigation request, and with an explicit order only when
every missing target comes after the found ones), and the missing ones are looked for again, the same way,
from where that mission left the drone (a target behind a shelf at the start shows from beside it) — one at
a time, a tracked one that facing does not show from a vantage point ``APPROACH_M`` away (``look_towards``
with ``approach_m``) — each flown as a mission of its own before the next is looked for. Otherwise, or if it
is still missing then, nothing (more) is flown and the reply says what to try (the paper: "prompt the user to
retry the search using a modified prompt or detection threshold"). Only the first leg is previewed with
``plan_trajectory``: later legs start where the previous one ends and are planned at execution time from a
fresh observation.
"""

from __future__ import annotations

import math
from typing import Any

from server.agents.base import AgentOutcome, ToolCallResult, ToolSession
from server.agents.parsing import InstructionError, ParsedInstruction, parse_instruction
from tools.navigation.legs import first_clause

OTHER_VIEW = {"top": "fpv", "fpv": "top"}
RETRY_THRESHOLD = 0.2  # a target not found at the paper's 0.3 is looked for once more at this score


MAX_LOOKS = 3        # turns per target before grounding on what the views show
SCAN_STEP_DEG = 90.0  # heading step of a scan (the FPV camera sees 87 degrees across)
FACED_THRESHOLD = 0.2  # a tracked instance faced on purpose is ranked down to this detection score
APPROACH_M = 1.2      # a target still unseen when faced is looked at again from a vantage point this far


def needs_look(tv: dict[str, Any]) -> bool:
    """Neither view shows the target whole (the top view misses it or cuts it off at its border, and the FPV does
    not see it whole within its planner's range), and no sighting of it is pinned down by motion capture (a
    detection, cut off or not, associated with a tracked object of the target's category: plan_mission then
    takes the tracked position, so a cut-off box is no reason to turn)."""
    ev = {e["view"]: e for e in tv.get("evidence", [])}
    top, fpv = ev.get("top", {}), ev.get("fpv", {})
    top_whole = bool(top.get("detected")) and not top.get("truncated")
    fpv_good = bool(fpv.get("detected")) and not fpv.get("truncated") and bool(fpv.get("within_fpv_range"))
    cat = tv.get("matched_category")
    pinned = bool(cat) and any(e.get("detected") and e.get("tracked_category") == cat for e in (top, fpv))
    return not top_whole and not fpv_good and not pinned


def look_arguments(tv: dict[str, Any], tracked_at: dict[str, list[list[float]]] | None = None,
                   drone_xy=None) -> dict[str, Any]:
    """Face a sighting cut off at an image border (top view first: it knows where the target is even when cut
    off); else the nearest object motion capture tracks under the target's category (``tracked_at``: category
    -> positions; it says where to look, the detector still has to find it there); otherwise turn
    ``SCAN_STEP_DEG`` and look again (a scan). Where motion capture tracks the category, a cut-off sighting that
    ``ground`` did not associate with one of those objects is a look-alike (the red box for "the scarlet
    extinguisher"): the tracked object is faced instead."""
    ev = {e["view"]: e for e in tv.get("evidence", [])}
    category = tv.get("matched_category")
    spots = (tracked_at or {}).get(category or "", [])
    for view in ("top", "fpv"):
        e = ev.get(view, {})
        if e.get("detected") and e.get("truncated") and e.get("world"):
            if not spots or e.get("tracked_category") == category:
                return {"target_world": [float(e["world"][0]), float(e["world"][1])]}
    if spots:
        here = drone_xy if drone_xy is not None else (0.0, 0.0)
        x, y = min(spots, key=lambda p: math.hypot(p[0] - here[0], p[1] - here[1]))[:2]
        return {"target_world": [float(x), float(y)]}
    return {"turn_deg": SCAN_STEP_DEG}


def unseen_instances(seen: set[str | None], category: str | None, observation: dict[str, Any]
                     ) -> list[list[float]]:
    """Floor points of the objects motion capture tracks under ``category`` whose ids are not in ``seen`` (the
    candidates a "nearest to" ranking compared): instances it has not compared, which may be the nearest."""
    if not category:
        return []
    return [[float(o["position"][0]), float(o["position"][1])] for o in observation.get("tracked_objects", [])
            if o["category"] == category and o["id"] not in seen]


def plausible(g: dict[str, Any], tv: dict[str, Any] | None, tracked: set[str]) -> bool:
    """Some candidate is plausibly the target: ``ground`` found no doubt about it (it is not under the drone, not
    on a tracked object of another category, on a tracked object of the target's category when motion capture
    tracks that category, and not a likely look-alike of a marked kind none of which is tracked) —
    plan_mission applies the same test and refuses a doubted detection. ``tracked``: the categories motion
    capture tracks, for ground outputs without doubts."""
    cands = g.get("candidates", [])
    if any("doubt" in c for c in cands):
        return any(c.get("doubt") is None for c in cands)
    cat = (tv or {}).get("matched_category")
    if not cat or cat not in tracked:
        return True
    return any(c.get("tracked_category") == cat for c in cands)


def best_candidate(g: dict[str, Any], tv: dict[str, Any] | None) -> dict[str, Any]:
    """The best-scoring candidate ``ground`` has no doubt about (on a tracked object of the target's category
    where motion capture tracks it), else the best-scoring one."""
    cat = (tv or {}).get("matched_category")
    cands = g["candidates"]
    return next((c for c in cands if "doubt" in c and c["doubt"] is None),
                next((c for c in cands if cat and c.get("tracked_category") == cat), cands[0]))


def _evidence(views: ToolCallResult) -> dict[str, dict[str, Any]]:
    """target -> select_views' verdict on it (empty when select_views failed)."""
    if views.is_error or not views.structured:
        return {}
    return {tv["target"]: tv for tv in views.structured.get("targets", [])}


class ToolFailure(RuntimeError):
    """A tool failed for a reason other than 'not found' (missing weights, lost link)."""


def _is_not_found(text: str) -> bool:
    return "[target_not_found]" in text or "[unknown_target]" in text


class OfflineAgent:
    name = "offline"

    def __init__(self, *, preview_first_leg: bool = True, execute: bool = True, leg_timeout_s: float = 60.0,
                 seed: int = 0) -> None:
        self.preview_first_leg = preview_first_leg
        self.execute = execute
        self.leg_timeout_s = leg_timeout_s
        self.seed = seed

    async def run(self, instruction: str, session: ToolSession, *, history: list[Any] | None = None) -> AgentOutcome:
        if len(session.drones) > 1:  # a fleet mission: the targets shared among the drones (server.agents.fleet_split)
            from server.agents.fleet_split import FleetSplit

            out = await FleetSplit(lambda text, share: self._run(text, share, None)).run(instruction, session)
            out.history = [*(history or []), *out.history]
        else:
            out = await self._run(instruction, session, history)
        out.tool_calls = list(session.calls)
        return out

    async def _run(self, instruction: str, session: ToolSession, history: list[Any] | None) -> AgentOutcome:
        notes: list[str] = []  # said in the reply: turns taken, lowered thresholds
        history = list(history or [])
        history.append({"role": "user", "content": instruction})
        out = AgentOutcome(agent=self.name, instruction=instruction, success=False, reply="")
        try:
            parsed = parse_instruction(instruction)
        except InstructionError as exc:
            return self._finish(out, history, reply=str(exc), error=str(exc))
        out.targets = list(parsed.targets)
        session.on_event("parsed", parsed.model_dump())

        obs = await session.call("observe", {"refresh": True})
        if obs.is_error:
            return self._finish(out, history, reply=f"could not observe: {obs.text}", error=obs.text)
        out.observation = obs.structured

        try:
            legs, missing = await self._ground_targets(parsed, session, out, notes)
        except ToolFailure as exc:
            return self._finish(out, history, reply=f"grounding failed: {exc}", error=str(exc))
        later = self._search_later(parsed, legs, missing)
        if missing and not later:  # the paper: prompt the user to retry rather than fly part of the request
            return self._finish(out, history, reply=self._not_found_reply(missing, legs), error=f"not found: "
                                f"{', '.join(missing)}")

        # A landing site goes last, so the legs keep their order then (the planner's 'auto' may reorder).
        if legs:
            refusal = await self._fly(legs, instruction, parsed.ordered or parsed.then_land, session, out)
            if refusal is not None:
                return self._finish(out, history, reply=refusal, error=refusal)
            if not self.execute:
                return self._finish(out, history, reply=self._describe_plan(out.plan, missing) + " (not executed)")

        searched_again = bool(later) and (not legs or out.success)
        if searched_again:
            # one target at a time, each flown before the next is looked for: looking may move the drone (an
            # approach), which would leave an earlier grounding's pixels and "under the drone" checks stale
            missing = []
            for target in later:
                try:
                    more, still = await self._search_again(target, session, out, notes, moved=bool(legs))
                except ToolFailure as exc:
                    return self._finish(out, history, reply=f"grounding failed: {exc}", error=str(exc))
                missing += still
                if more:
                    notes.append(f"'{target}' was not in view at the start; I found it "
                                 + ("after flying to the others" if legs else "from closer by"))
                    refusal = await self._fly(more, instruction, parsed.ordered, session, out)
                    if refusal is not None:
                        out.success = False
                        notes.append(refusal)
        reply = self._describe_result(out.plan, out.result, missing, notes) if out.plan else \
            "".join(f"Note: {n}. " for n in notes if "doubtful" in n)
        if missing:
            out.success = False
            reply = (reply + " " + self._not_found_reply(missing, [], flown=bool(legs),
                                                         searched_again=searched_again)).strip()
        return self._finish(out, history, reply=reply, error=f"not found: {', '.join(missing)}" if missing else None)

    async def _fly(self, legs: list[dict[str, Any]], instruction: str, as_given: bool, session: ToolSession,
                   out: AgentOutcome) -> str | None:
        """plan_mission, a preview of its first leg, execute_mission (unless ``execute`` is off), recorded in
        ``out``; the reason when the plan was refused or could not be executed, else None."""
        plan = await session.call("plan_mission", {"targets": legs, "instruction": instruction,
                                                   "order": "as_given" if as_given else "auto"})
        if plan.is_error:
            return f"planning failed: {plan.text}"
        assert plan.structured is not None
        if not plan.structured.get("accepted") or not plan.structured.get("plan_id"):
            return f"The mission plan was refused: {plan.structured.get('refusal') or 'the plan was refused'}"
        out.record_plan(plan.structured)
        plan_id = plan.structured["plan_id"]
        if self.preview_first_leg:
            traj = await session.call("plan_trajectory", {"plan_id": plan_id, "leg_index": 0, "seed": self.seed})
            if not traj.is_error and traj.structured is not None:
                out.trajectories.append(traj.structured)
        if not self.execute:
            return None
        res = await session.call("execute_mission", {"plan_id": plan_id, "leg_timeout_s": self.leg_timeout_s,
                                                     "seed": self.seed})
        if res.is_error or res.structured is None:
            return f"execution failed: {res.text}"
        out.record_result(res.structured)
        return None

    def _search_later(self, parsed: ParsedInstruction, legs: list[dict[str, Any]], missing: list[str]) -> list[str]:
        """The missing targets to look for again once the found ones are flown, this time also from closer by (a
        tracked target is approached): a target hidden from where the drone starts (behind a shelf, cut off at
        the top view's corner) often shows from where another target leaves it, or from beside the furniture.
        Only for plain navigation requests, and, when the user gave an order, only when every missing target
        comes after every found one."""
        if not (missing and self.execute and parsed.task == "navigate" and not parsed.then_land):
            return []
        if parsed.ordered and legs:
            found = {leg["target"] for leg in legs}
            pos = {t: i for i, t in enumerate(parsed.targets)}
            if max(pos[t] for t in found) > min(pos[t] for t in missing):
                return []
        return list(missing)

    async def _search_again(self, target: str, session: ToolSession, out: AgentOutcome, notes: list[str], *,
                            moved: bool) -> tuple[list[dict[str, Any]], list[str]]:
        """Look for ``target`` again, approaching it if it is tracked; ``moved``: the drone has flown since the
        first search (else only an approach can show something new, so an untracked target is not retried)."""
        obs = await session.call("observe", {"refresh": True})
        if obs.is_error or obs.structured is None:
            return [], [target]
        views = await session.call("select_views", {"targets": [target]})
        tracked = {o["category"] for o in obs.structured.get("tracked_objects", [])}
        if not moved and not ({tv.get("matched_category") for tv in (views.structured or {}).get("targets", [])}
                              & tracked):
            return [], [target]
        return await self._find([target], session, out, notes, obs.structured, views, allow_approach=True)

    @staticmethod
    def _not_found_reply(missing: list[str], found: list[dict[str, Any]], *, flown: bool = False,
                         searched_again: bool = False) -> str:
        """What to say about targets not found: before anything was flown (``found``: what was), or after
        flying the others, having looked again from there (``searched_again``) or not (that mission failed)."""
        text = f"I could not find {', '.join(missing)} in either view (detection threshold 0.3)"
        if not flown:
            got = ", ".join(leg["target"] for leg in found)
            text += (f"; I did find {got}" if got else "") + ". Nothing was flown."
        elif searched_again:
            text += ", not even from where the other targets left the drone."
        else:
            text += "; I did not look again, as the mission to the others did not finish."
        return text + (" Try another name for it (e.g. a synonym), ask me to use a lower detection threshold, or "
                       "move the drone so the FPV camera faces it.")

    # ---- steps --------------------------------------------------------------------------------------------
    async def _ground_targets(self, parsed: ParsedInstruction, session: ToolSession, out: AgentOutcome,
                              notes: list[str]) -> tuple[list[dict[str, Any]], list[str]]:
        """LegRequests for plan_mission, and the targets that were not found; what the reply should mention
        goes to ``notes``."""
        if parsed.task == "landing_site":
            ranked = await session.call("rank_candidates", {"target": parsed.targets[0],
                                                            "criterion": "least_cluttered", "view": "top"})
            return self._ranked_leg(parsed.targets[0], "top", ranked, out)

        views = await session.call("select_views", {"targets": parsed.targets})
        if parsed.task == "nearest_to":
            tv = _evidence(views).get(parsed.targets[0], {})
            view = tv.get("recommended_view") or "top"
            category, observation = tv.get("matched_category"), out.observation or {}
            view, ranked, seen = await self._rank_nearest(session, parsed.targets[0], parsed.reference, view)
            tracked_ids = {o["id"] for o in observation.get("tracked_objects", []) if o["category"] == category}
            for spot in unseen_instances(seen, category, observation)[:MAX_LOOKS]:
                # motion capture tracks an instance neither view ranked: it may be the nearest, so look at it
                look = await session.call("look_towards", {"target_world": spot})
                if look.is_error:
                    break
                notes.append(f"turned the drone to look at a '{parsed.targets[0]}' that motion capture tracks "
                             "and no view showed")
                view, ranked, seen = await self._rank_nearest(session, parsed.targets[0], parsed.reference, view)
                if spot in unseen_instances(seen, category, observation):
                    # faced, it can still score under the threshold (trial 97 under load: 2.3 m away, partly
                    # behind the reference, 0.27): rank again lower, and keep that ranking only when its best is
                    # an instance motion capture tracks (a look-alike under the threshold must not win)
                    low_view, low_ranked, low_seen = await self._rank_nearest(
                        session, parsed.targets[0], parsed.reference, view, threshold=FACED_THRESHOLD)
                    best = {} if low_ranked.is_error else ((low_ranked.structured or {}).get("ranked") or [{}])[0]
                    if (best.get("candidate") or {}).get("tracked_object_id") in tracked_ids:
                        view, ranked, seen = low_view, low_ranked, seen | low_seen
                if not unseen_instances(seen, category, observation):
                    break
            return self._ranked_leg(parsed.targets[0], view, ranked, out)

        legs, missing = await self._find(parsed.targets, session, out, notes, out.observation or {}, views)
        if parsed.then_land:
            ranked = await session.call("rank_candidates", {"target": "landing site", "criterion": "least_cluttered",
                                                            "view": "top"})
            land_legs, land_missing = self._ranked_leg("landing site", "top", ranked, out)
            legs += land_legs
            missing += land_missing
        return legs, missing

    async def _find(self, targets: list[str], session: ToolSession, out: AgentOutcome, notes: list[str],
                    observation: dict[str, Any], views: ToolCallResult, *, allow_approach: bool = False
                    ) -> tuple[list[dict[str, Any]], list[str]]:
        """Look for and ground each target, starting from ``views`` (select_views of ``targets`` on
        ``observation``): LegRequests of the found ones, and the targets not found. ``allow_approach``: a
        target still unseen once faced is looked at again from a vantage point (moving the drone: only for a
        lone target, whose grounding nothing earlier depends on)."""
        evidence = _evidence(views)
        recommended = {t: tv.get("recommended_view") for t, tv in evidence.items()}
        tracked_objects = observation.get("tracked_objects", [])
        tracked = {o["category"] for o in tracked_objects}
        tracked_at: dict[str, list[list[float]]] = {}
        for o in tracked_objects:
            tracked_at.setdefault(o["category"], []).append(o["position"])
        drone_xy = (observation.get("drone") or {}).get("position", [0.0, 0.0])[:2]
        legs: list[dict[str, Any]] = []
        missing: list[str] = []
        for target in targets:
            tv = evidence.get(target)
            grounded, looks, spot, approached = None, 0, None, False
            while True:
                if tv is None or not needs_look(tv):
                    grounded = await self._ground(session, target, recommended.get(target) or "top",
                                                  tv=tv, tracked=tracked)
                    if grounded is not None and plausible(grounded[1], tv, tracked):
                        break
                if tv is None or not tv.get("matched_category") or looks >= MAX_LOOKS:
                    break
                if looks == 0:
                    args = look_arguments(tv, tracked_at, drone_xy)
                    spot = args.get("target_world")
                elif allow_approach and spot is not None and not approached:  # faced it, still unseen: go nearer
                    args, approached = {"target_world": spot, "approach_m": APPROACH_M}, True
                else:
                    args = {"turn_deg": SCAN_STEP_DEG}
                look = await session.call("look_towards", args)
                if look.is_error:  # a drone that cannot turn: ground on what there is
                    break
                looks += 1
                again = await session.call("select_views", {"targets": [target]})
                if again.is_error or not again.structured:
                    break
                tv = again.structured["targets"][0]
                recommended[target] = tv.get("recommended_view")
            if looks:
                notes.append(f"turned the drone {looks}x" + (" (once after flying closer)" if approached else "")
                             + f" to see '{target}' better")
            if grounded is None:
                grounded = await self._ground(session, target, recommended.get(target) or "top", tv=tv,
                                              tracked=tracked)
            if grounded is None or not plausible(grounded[1], tv, tracked):
                # retry once at a lower threshold; plan_mission still checks the association
                low = await self._ground(session, target, recommended.get(target) or "top", RETRY_THRESHOLD,
                                         tv=tv, tracked=tracked)
                if low is not None and plausible(low[1], tv, tracked):
                    grounded = low
                    notes.append(f"'{target}' was found only at detection threshold {RETRY_THRESHOLD}")
                elif grounded is None:
                    grounded = low  # None, or implausible too: reported below
            if grounded is not None and not plausible(grounded[1], tv, tracked):
                # plan_mission would refuse the whole plan for it: treat it as not found (searched again later)
                notes.append(f"the only detections of '{target}' were doubtful: "
                             + "; ".join(c["doubt"] for c in grounded[1]["candidates"][:2] if c.get("doubt")))
                grounded = None
            if grounded is None:
                missing.append(target)
                continue
            view, g = grounded
            out.groundings.append(g)
            legs.append({"target": target, "view": view, "grounding_id": best_candidate(g, tv)["grounding_id"]})
        return legs, missing

    @staticmethod
    async def _ground(session: ToolSession, target: str, first: str, threshold: float | None = None, *,
                      tv: dict[str, Any] | None = None, tracked: set[str] = frozenset()
                      ) -> tuple[str, dict[str, Any]] | None:
        """Ground in ``first``, then in the other view: (view, ground output) of the first view whose candidates
        are plausible (``plausible``), else of the first view with any candidates, else None."""
        fallback = None
        for view in (first, OTHER_VIEW[first]):
            args: dict[str, Any] = {"target": target, "view": view}
            if threshold is not None:
                args["threshold"] = threshold
            g = await session.call("ground", args)
            if not g.is_error and g.structured and g.structured.get("candidates"):
                if plausible(g.structured, tv, tracked):
                    return view, g.structured
                fallback = fallback or (view, g.structured)
            elif g.is_error and not _is_not_found(g.text):
                raise ToolFailure(g.text)  # the detector itself failed: no use trying other targets
        return fallback

    @staticmethod
    async def _rank_nearest(session: ToolSession, target: str, reference: str, view: str,
                            threshold: float | None = None) -> tuple[str, ToolCallResult, set[str | None]]:
        """rank_candidates(nearest_to) in ``view`` and in the other view; the view whose best candidate is nearer
        the reference wins. "Nearest" compares instances, and one view may show only the wrong one (the FPV
        camera sees what is in front; the top view misses what is hidden or outside it). Distances are world
        metres, so the two rankings compare. Also returns the motion-capture ids of the candidates either view
        ranked (``unseen_instances``)."""
        results = []
        for v in (view, "fpv" if view == "top" else "top"):
            args = {"target": target, "criterion": "nearest_to", "reference": reference, "view": v}
            ranked = await session.call("rank_candidates", args if threshold is None else {**args,
                                                                                           "threshold": threshold})
            best = [] if ranked.is_error else (ranked.structured or {}).get("ranked") or []
            results.append((best[0]["metric"] if best else math.inf, v, ranked))
        found = [r for r in results if r[0] < math.inf]
        _, v, ranked = min(found, key=lambda r: r[0]) if found else results[0]
        seen = {r["candidate"].get("tracked_object_id") for _, _, res in results
                if not res.is_error and res.structured for r in res.structured.get("ranked") or []}
        return v, ranked, seen

    @staticmethod
    def _ranked_leg(target: str, view: str, ranked: ToolCallResult,
                    out: AgentOutcome) -> tuple[list[dict[str, Any]], list[str]]:
        if ranked.is_error and not _is_not_found(ranked.text):
            raise ToolFailure(ranked.text)
        if ranked.is_error or not ranked.structured or not ranked.structured.get("best_grounding_id"):
            return [], [target]
        out.groundings.append(dict(ranked.structured, _view=view))
        return [{"target": target, "view": view, "grounding_id": ranked.structured["best_grounding_id"]}], []

    # ---- replies ------------------------------------------------------------------------------------------
    @staticmethod
    def _describe_plan(plan: dict[str, Any] | None, missing: list[str]) -> str:
        legs = (plan or {}).get("legs", [])
        parts = [f"{i + 1}. {leg['target']} ({leg['view']} view, {leg['planner']} planner)" for i, leg in enumerate(legs)]
        text = "Mission plan: " + "; ".join(parts) + "."
        if (plan or {}).get("order_reason"):
            text += f" Order: {plan['order_reason']}."
        if missing:
            text += f" Not found: {', '.join(missing)}."
        return text

    def _describe_result(self, plan, result, missing: list[str], notes: list[str]) -> str:
        text = self._describe_plan(plan, missing)
        legs = (result or {}).get("legs", [])
        planned = {leg["index"]: leg.get("planner") for leg in (plan or {}).get("legs", [])}
        done = [f"{leg['target']}: {leg['status']}" + (f" ({leg['cause']})" if leg.get("cause") else "")
                + (f", planned by the {leg['planner']} planner (its own camera could not show the goal)"
                   if leg.get("planner") and planned.get(leg["index"]) not in (None, leg["planner"]) else "")
                + (f", flown on the {leg['fallback']} fallback path "
                   f"({first_clause(leg.get('planner_message') or 'the diffusion planner failed')})"
                   if leg.get("fallback") else "")
                for leg in legs]
        ok = bool(result and result.get("success"))
        head = "Mission complete." if ok and not missing else "Mission finished with problems."
        said = "".join(f" Note: {n}." for n in notes)
        return f"{head} {text} Legs: {'; '.join(done)}. {(result or {}).get('message', '')}{said}".strip()

    @staticmethod
    def _finish(out: AgentOutcome, history: list[Any], *, reply: str, error: str | None = None) -> AgentOutcome:
        out.reply = reply
        out.error = error
        history.append({"role": "assistant", "content": reply})
        out.history = history
        return out
