"""Both agents over a real in-memory MCP client. The Claude agent talks to the real anthropic SDK whose HTTP
transport is mocked: a scripted model that reads the tool results it is sent and answers tool_use blocks."""

from __future__ import annotations

import json

import httpx2
import pytest
from anthropic import AsyncAnthropic
from mcp import Client

from server.agents.base import ToolSession
from server.agents.claude import ClaudeAgent
from server.agents.offline import OfflineAgent

pytestmark = pytest.mark.anyio


async def _run(agent, mcp_server, instruction, history=None):
    events = []
    async with Client(mcp_server) as client:
        session = ToolSession(client, lambda kind, data: events.append((kind, data)))
        outcome = await agent.run(instruction, session, history=history)
    return outcome, events


def _calls(outcome):
    return [c.name for c in outcome.tool_calls]


# ---- offline agent ------------------------------------------------------------------------------------------
async def test_offline_scenario1_and_follow_up(mcp_server, fake_ctx):
    agent = OfflineAgent()
    out, events = await _run(agent, mcp_server, "find the blue box, fire extinguisher, and the black box.")
    assert out.success, out.reply
    assert _calls(out) == ["observe", "select_views", "ground", "ground", "ground", "plan_mission",
                           "plan_trajectory", "execute_mission"]
    assert [c.arguments.get("view") for c in out.tool_calls if c.name == "ground"] == ["top", "fpv", "top"]
    assert [leg["target"] for leg in out.plan["legs"]] == ["fire extinguisher", "blue box", "black box"]
    assert [leg["status"] for leg in out.result["legs"]] == ["reached"] * 3
    assert any(k == "progress" for k, _ in events)
    # the follow-up continues from where the drone is, with the session's history
    out2, _ = await _run(agent, mcp_server, "find the drawer", history=out.history)
    assert out2.success and [leg["target"] for leg in out2.plan["legs"]] == ["drawer"]
    assert out2.plan["legs"][0]["view"] == "fpv"
    assert [m["role"] for m in out2.history] == ["user", "assistant", "user", "assistant"]


@pytest.mark.parametrize("text,targets", [
    ("find the drawer and the blue box.", ["drawer", "blue box"]),
    ("find the briefcase, vacuum cleaner, heater, and the water can.",
     ["briefcase", "heater", "vacuum cleaner", "water can"]),  # FPV legs first, as in the paper
    ("look for the suitcase and the extinguisher", ["suitcase", "extinguisher"]),
])
async def test_offline_paper_instructions(mcp_server, text, targets):
    out, _ = await _run(OfflineAgent(), mcp_server, text)
    assert out.success, out.reply
    assert [leg["target"] for leg in out.plan["legs"]] == targets


async def test_offline_landing_site_ranks_least_cluttered(mcp_server):
    out, _ = await _run(OfflineAgent(), mcp_server, "find the cleanest landing site for the drone.")
    assert out.success, out.reply
    rank = [c for c in out.tool_calls if c.name == "rank_candidates"]
    assert len(rank) == 1 and rank[0].arguments["criterion"] == "least_cluttered"
    assert out.plan["legs"][0]["goal_world"][:2] == [-0.9, 1.0]  # the clutter-0.05 site, not the 0.35 one
    assert _calls(out) == ["observe", "rank_candidates", "plan_mission", "plan_trajectory", "execute_mission"]


async def test_offline_targets_then_landing_site_last(mcp_server):
    out, _ = await _run(OfflineAgent(), mcp_server, "find the blue box, then land on the cleanest landing pad")
    assert out.success, out.reply
    assert [leg["target"] for leg in out.plan["legs"]] == ["blue box", "landing site"]
    assert [c.arguments.get("order") for c in out.tool_calls if c.name == "plan_mission"] == ["as_given"]


async def test_offline_turns_towards_a_target_cut_off_at_the_border(mcp_server, fake_ctx):
    # the top view sees the person only cut off at its border and the FPV not at all: the agent faces the
    # partial sighting, looks again, and grounds it in the FPV view that now sees it whole
    out, _ = await _run(OfflineAgent(), mcp_server, "find the person")
    assert out.success, out.reply
    assert _calls(out)[:5] == ["observe", "select_views", "look_towards", "select_views", "ground"]
    look = next(c for c in out.tool_calls if c.name == "look_towards")
    assert look.arguments == {"target_world": [1.2, 0.2]}
    assert out.plan["legs"][0]["view"] == "fpv" and fake_ctx.looks == 1
    assert "turned the drone 1x" in out.reply


async def test_offline_flies_closer_to_a_tracked_target_neither_camera_sees(mcp_server, fake_ctx):
    """Motion capture places the crate, but facing it shows nothing (something hides it): the agent looks again
    from a vantage point (look_towards with approach_m), then grounds and flies it."""
    out, _ = await _run(OfflineAgent(), mcp_server, "find the crate")
    assert out.success, out.reply
    looks = [c.arguments for c in out.tool_calls if c.name == "look_towards"]
    # the first search only turns (it faces the tracked spot, then scans); the second approaches
    assert looks[0] == {"target_world": [1.0, 1.0]} and all("approach_m" not in a for a in looks[:3])
    assert looks[-2:] == [{"target_world": [1.0, 1.0]}, {"target_world": [1.0, 1.0], "approach_m": 1.2}]
    assert "once after flying closer" in out.reply and "from closer by" in out.reply


async def test_offline_missing_target_reports_what_to_try(mcp_server):
    out, _ = await _run(OfflineAgent(), mcp_server, "find the unicorn")
    assert not out.success
    assert "unicorn" in out.reply and "threshold" in out.reply
    # tried both views at the paper's threshold, then both once more at the lower retry threshold
    assert [(c.arguments["view"], c.arguments.get("threshold")) for c in out.tool_calls if c.name == "ground"] == \
        [("top", None), ("fpv", None), ("top", 0.2), ("fpv", 0.2)]
    assert "execute_mission" not in _calls(out)


async def test_offline_flies_found_targets_then_looks_again_for_the_hidden_one(mcp_server, fake_ctx):
    out, _ = await _run(OfflineAgent(), mcp_server, "find the drawer and the toolbox")
    assert out.success, out.reply
    calls = _calls(out)
    assert calls.count("execute_mission") == 2 and calls.count("observe") == 2
    # searched for the toolbox from the start first (turns included), flew the drawer, found it from there
    assert calls.index("look_towards") < calls.index("execute_mission")
    assert [leg["target"] for leg in out.plan["legs"]] == ["drawer", "toolbox"]
    assert [leg["index"] for leg in out.result["legs"]] == [0, 1]
    assert [leg["status"] for leg in out.result["legs"]] == ["reached"] * 2 and len(out.plan["plan_ids"]) == 2
    assert "after flying to the others" in out.reply
    assert fake_ctx.position[:2] == [-1.1, 1.1]


async def test_offline_target_missing_everywhere_is_reported_after_the_others(mcp_server, fake_ctx):
    out, _ = await _run(OfflineAgent(), mcp_server, "find the drawer and the unicorn")
    assert not out.success and out.error == "not found: unicorn"
    assert [leg["status"] for leg in out.result["legs"]] == ["reached"]
    assert _calls(out).count("execute_mission") == 1
    assert "unicorn" in out.reply and "not even from where the other targets left the drone" in out.reply


async def test_offline_ordered_request_missing_its_first_target_flies_nothing(mcp_server, fake_ctx):
    out, _ = await _run(OfflineAgent(), mcp_server, "first find the unicorn, then the drawer")
    assert not out.success and out.result is None
    assert "unicorn" in out.reply and "drawer" in out.reply and "Nothing was flown" in out.reply
    assert "plan_mission" not in _calls(out) and fake_ctx.position == [0.0, -1.1, 0.0]


def test_outcome_record_of_a_replanned_and_a_follow_up_mission():
    from server.agents.base import AgentOutcome

    def plan(pid, *targets):
        return {"accepted": True, "plan_id": pid, "order_reason": f"{pid} order",
                "legs": [{"index": i, "target": t} for i, t in enumerate(targets)]}

    def result(pid, ok, *targets):
        return {"plan_id": pid, "success": ok, "duration_s": 2.0, "collided": False, "message": f"{pid} done",
                "legs": [{"index": i, "target": t, "status": "reached"} for i, t in enumerate(targets)]}

    out = AgentOutcome(agent="x", instruction="y", success=False, reply="")
    out.record_plan(plan("p1", "a"))
    out.record_plan(plan("p2", "a", "b"))  # re-planned before flying: replaces p1
    assert out.plan["plan_id"] == "p2" and "plan_ids" not in out.plan
    out.record_result(result("p2", True, "a", "b"))
    assert out.success and out.result["plan_id"] == "p2"
    out.record_plan(plan("p3", "c"))  # a follow-up mission after a flown one: continues the record
    assert [(leg["index"], leg["target"]) for leg in out.plan["legs"]] == [(0, "a"), (1, "b"), (2, "c")]
    assert out.plan["plan_ids"] == ["p2", "p3"] and out.plan["order_reason"] == "p2 order; then: p3 order"
    out.record_result(result("p3", False, "c"))
    assert not out.success and [leg["index"] for leg in out.result["legs"]] == [0, 1, 2]
    assert out.result["duration_s"] == 4.0 and out.result["plan_ids"] == ["p2", "p3"]


# ---- Claude agent, Anthropic API mocked at the HTTP layer ---------------------------------------------------
def _message(content, stop_reason, n):
    return {"id": f"msg_{n}", "type": "message", "role": "assistant", "model": "claude-sonnet-4-6",
            "content": content, "stop_reason": stop_reason, "stop_sequence": None,
            "usage": {"input_tokens": 1000 + n, "output_tokens": 50 + n}}


def _tool_use(n, name, args):
    return {"type": "tool_use", "id": f"toolu_{n}", "name": name, "input": args}


class ScriptedModel:
    """Plays Claude: a fixed plan of turns; later turns read ids out of the tool results it was sent."""

    def __init__(self):
        self.requests: list[dict] = []

    @staticmethod
    def _results(body):
        last = body["messages"][-1]
        return [b for b in last["content"] if isinstance(b, dict) and b.get("type") == "tool_result"]

    @staticmethod
    def _json(result):
        return json.loads(next(c["text"] for c in result["content"] if c["type"] == "text" and c["text"].startswith("{")))

    def __call__(self, request: httpx2.Request) -> httpx2.Response:
        assert request.url.path == "/v1/messages"
        body = json.loads(request.content)
        self.requests.append(body)
        n = len(self.requests)
        if n == 1:
            msg = _message([{"type": "text", "text": "Let me look."}, _tool_use(1, "observe", {})], "tool_use", n)
        elif n == 2:
            msg = _message([_tool_use(2, "select_views", {"targets": ["drawer", "blue box"]})], "tool_use", n)
        elif n == 3:  # an invalid call: the model gets the error back and must recover
            msg = _message([_tool_use(3, "ground", {"target": "drawer", "view": "sideways"})], "tool_use", n)
        elif n == 4:  # two tool calls in one turn
            msg = _message([_tool_use(4, "ground", {"target": "drawer", "view": "fpv"}),
                            _tool_use(5, "ground", {"target": "blue box", "view": "top"})], "tool_use", n)
        elif n == 5:
            ids = [self._json(r)["candidates"][0]["grounding_id"] for r in self._results(body)]
            msg = _message([_tool_use(6, "plan_mission", {
                "targets": [{"target": "drawer", "view": "fpv", "grounding_id": ids[0]},
                            {"target": "blue box", "view": "top", "grounding_id": ids[1]}],
                "instruction": "find the drawer and the blue box"})], "tool_use", n)
        elif n == 6:
            plan_id = self._json(self._results(body)[0])["plan_id"]
            msg = _message([_tool_use(7, "execute_mission", {"plan_id": plan_id})], "tool_use", n)
        else:
            msg = _message([{"type": "text", "text": "Done: reached the drawer, then the blue box."}], "end_turn", n)
        return httpx2.Response(200, json=msg)


def _claude(handler, **kw):
    client = AsyncAnthropic(api_key="sk-test", base_url="http://anthropic.test",
                            http_client=httpx2.AsyncClient(transport=httpx2.MockTransport(handler)), max_retries=0)
    return ClaudeAgent(client, model="claude-sonnet-4-6", system_prompt="SYSTEM", **kw)


async def test_claude_tool_loop_with_recovery(mcp_server):
    model = ScriptedModel()
    out, events = await _run(_claude(model), mcp_server, "find the drawer and the blue box")
    assert out.success, out.reply
    assert out.reply == "Done: reached the drawer, then the blue box."
    assert _calls(out) == ["observe", "select_views", "ground", "ground", "ground", "plan_mission", "execute_mission"]
    # the request carried the tools from MCP, the model from settings and the system prompt
    first = model.requests[0]
    assert first["model"] == "claude-sonnet-4-6"
    assert first["system"] == [{"type": "text", "text": "SYSTEM", "cache_control": {"type": "ephemeral"}}]
    assert first["tools"][-1]["cache_control"] == {"type": "ephemeral"}
    assert {t["name"] for t in first["tools"]} >= {"observe", "ground", "execute_mission"}
    assert first["tools"][0]["input_schema"]["type"] == "object"
    # both camera images went to the model with the observe result
    obs_result = ScriptedModel._results(model.requests[1])[0]
    images = [c for c in obs_result["content"] if c["type"] == "image"]
    assert len(images) == 2 and images[0]["source"]["media_type"] == "image/png"
    assert obs_result["is_error"] is False
    # the invalid call was answered with a tool error naming the bad field, and the loop continued
    bad = ScriptedModel._results(model.requests[3])[0]
    assert bad["is_error"] is True and "view" in bad["content"][0]["text"]
    assert [len(ScriptedModel._results(r)) for r in model.requests[1:]] == [1, 1, 1, 2, 1, 1]
    # token use summed over the 7 turns
    assert out.usage.iterations == 7
    assert out.usage.input_tokens == sum(1000 + n for n in range(1, 8))
    assert out.usage.output_tokens == sum(50 + n for n in range(1, 8))
    assert out.plan["plan_id"] and out.result["success"]
    # the history kept for a follow-up has no images left in it
    blocks = [c for m in out.history if isinstance(m["content"], list) for b in m["content"]
              for c in (b.get("content") if isinstance(b.get("content"), list) else [b])]
    assert not [c for c in blocks if c.get("type") == "image"]
    assert any("image from an earlier observation omitted" in c.get("text", "") for c in blocks)


class TwoMissionModel(ScriptedModel):
    """Plays Claude on a target hidden from the start: flies the drawer, looks again, then flies the toolbox."""

    def __call__(self, request: httpx2.Request) -> httpx2.Response:
        body = json.loads(request.content)
        self.requests.append(body)
        n, res = len(self.requests), self._results(body)
        script = {1: ("observe", {}), 2: ("ground", {"target": "drawer", "view": "fpv"}),
                  5: ("observe", {}), 6: ("ground", {"target": "toolbox", "view": "top"})}
        if n in script:
            msg = _message([_tool_use(n, *script[n])], "tool_use", n)
        elif n in (3, 7):
            gid = self._json(res[0])["candidates"][0]["grounding_id"]
            target = "drawer" if n == 3 else "toolbox"
            msg = _message([_tool_use(n, "plan_mission", {"targets": [{"target": target, "grounding_id": gid}],
                                                          "instruction": "find the drawer and the toolbox"})],
                           "tool_use", n)
        elif n in (4, 8):
            msg = _message([_tool_use(n, "execute_mission", {"plan_id": self._json(res[0])["plan_id"]})],
                           "tool_use", n)
        else:
            msg = _message([{"type": "text", "text": "Reached the drawer, then found and reached the toolbox."}],
                           "end_turn", n)
        return httpx2.Response(200, json=msg)


async def test_claude_follow_up_mission_is_recorded_with_the_first(mcp_server):
    out, _ = await _run(_claude(TwoMissionModel()), mcp_server, "find the drawer and the toolbox")
    assert out.success, out.reply
    assert _calls(out).count("execute_mission") == 2
    assert [leg["target"] for leg in out.plan["legs"]] == ["drawer", "toolbox"] == out.targets
    assert [(leg["index"], leg["status"]) for leg in out.result["legs"]] == [(0, "reached"), (1, "reached")]
    assert len(out.result["plan_ids"]) == 2 and out.result["success"]


async def test_claude_iteration_bound(mcp_server):
    def forever(request):
        n = forever.n = getattr(forever, "n", 0) + 1
        return httpx2.Response(200, json=_message([_tool_use(n, "get_drone_state", {})], "tool_use", n))

    out, _ = await _run(_claude(forever, max_iterations=3), mcp_server, "hover around")
    assert out.usage.iterations == 3 and forever.n == 3
    assert not out.success and "3 model turns" in out.error


async def test_claude_api_error_is_a_clear_failure(mcp_server):
    def fail(request):
        return httpx2.Response(529, json={"type": "error", "error": {"type": "overloaded_error", "message": "busy"}})

    out, events = await _run(_claude(fail), mcp_server, "find the drawer")
    assert not out.success
    assert "529" in out.error and "offline" in out.error
    assert ("llm_error", {"error": out.error}) in events


def test_look_arguments_face_a_sighting_then_the_tracked_object_then_scan():
    """Where the offline agent looks for a target neither view shows whole: a cut-off sighting first (unless motion
    capture tracks the category elsewhere), else the nearest motion-capture object of its category, else a
    90-degree scan."""
    from server.agents.offline import SCAN_STEP_DEG, look_arguments

    # ground associates a sighting with a tracked object within its radius (0.5 m), preferring the target's kind
    cut_off = {"matched_category": "drawer",
               "evidence": [{"view": "top", "detected": True, "truncated": True, "world": [1.1, 0.0, 0.4],
                             "tracked_category": "drawer"}, {"view": "fpv", "detected": False}]}
    look_alike = {"matched_category": "drawer",
                  "evidence": [{"view": "top", "detected": True, "truncated": True, "world": [1.1, 0.0, 0.4],
                                "tracked_category": None}, {"view": "fpv", "detected": False}]}
    unseen = {"matched_category": "drawer", "evidence": [{"view": "top", "detected": False},
                                                        {"view": "fpv", "detected": False}]}
    tracked = {"drawer": [[1.2, 0.3, 0.0], [-0.5, 0.4, 0.0]], "bin": [[0.1, 0.1, 0.0]]}
    assert look_arguments(cut_off, tracked, (0.0, 0.0)) == {"target_world": [1.1, 0.0]}
    assert look_arguments(look_alike, {}, (0.0, 0.0)) == {"target_world": [1.1, 0.0]}  # nothing tracked to doubt it
    assert look_arguments(unseen, tracked, (0.0, 0.0)) == {"target_world": [-0.5, 0.4]}  # the nearer drawer
    # a cut-off sighting ground associated with no tracked drawer is a look-alike: face a tracked drawer instead
    # (generated scenario 177: "the scarlet extinguisher" was a red box at the top image's border)
    far = {"drawer": [[1.2, 1.2, 0.0], [-0.5, 0.4, 0.0]]}
    assert look_arguments(look_alike, far, (0.0, 0.0)) == {"target_world": [-0.5, 0.4]}
    assert look_arguments(unseen, {"bin": tracked["bin"]}, (0.0, 0.0)) == {"turn_deg": SCAN_STEP_DEG}
    assert look_arguments(unseen) == {"turn_deg": SCAN_STEP_DEG}


def test_a_cut_off_sighting_on_the_tracked_object_needs_no_look():
    """Cut off at the top image's border and unseen in the FPV: look for it — unless the cut-off detection sits on
    a motion-capture object of the target's category (plan_mission flies to the tracked position)."""
    from server.agents.offline import needs_look

    def tv(tracked_category):
        return {"matched_category": "heater",
                "evidence": [{"view": "top", "detected": True, "truncated": True, "tracked_category": tracked_category},
                             {"view": "fpv", "detected": False}]}

    assert needs_look(tv(None)) and needs_look(tv("bin"))
    assert not needs_look(tv("heater"))
