"""Every tool through a real in-memory MCP Client: schemas, annotations, structured output, images, errors,
progress, cancellation and the one-mission-per-drone rule."""

from __future__ import annotations

import base64

import anyio
import pytest
from mcp import Client
from mcp_types import ImageContent

pytestmark = pytest.mark.anyio

EXPECTED = {"observe", "select_views", "look_towards", "ground", "rank_candidates", "plan_mission",
            "plan_trajectory", "execute_mission", "get_drone_state", "abort_mission"}


async def _plan(client, targets=("blue box", "drawer")) -> str:
    legs = []
    for t in targets:
        g = await client.call_tool("ground", {"target": t, "view": "top"})
        legs.append({"target": t, "grounding_id": g.structured_content["candidates"][0]["grounding_id"]})
    plan = await client.call_tool("plan_mission", {"targets": legs})
    assert not plan.is_error, plan.content
    return plan.structured_content["plan_id"]


async def test_list_tools_schemas_and_annotations(mcp_server):
    async with Client(mcp_server) as client:
        tools = {t.name: t for t in (await client.list_tools()).tools}
    assert EXPECTED <= set(tools)
    ground = tools["ground"]
    assert set(ground.input_schema["required"]) == {"target", "view"}
    assert "description" in ground.input_schema["properties"]["target"]  # Field(description=...) reaches the LLM
    assert ground.output_schema["title"] == "GroundOutput"
    assert ground.annotations.read_only_hint is True and ground.annotations.destructive_hint is False
    ex = tools["execute_mission"]
    assert ex.annotations.read_only_hint is False and ex.annotations.destructive_hint is True
    assert tools["abort_mission"].annotations.destructive_hint is False


async def test_observe_returns_structured_output_and_both_images(mcp_server):
    async with Client(mcp_server) as client:
        res = await client.call_tool("observe", {"refresh": True})
    assert not res.is_error
    assert res.structured_content["observation_id"] == "obs-1"
    assert {v["view"] for v in res.structured_content["views"]} == {"fpv", "top"}
    images = [b for b in res.content if isinstance(b, ImageContent)]
    assert len(images) == 2 and all(b.mime_type == "image/png" for b in images)
    assert all(base64.b64decode(b.data)[:8] == b"\x89PNG\r\n\x1a\n" for b in images)


async def test_every_tool_callable(mcp_server, fake_ctx):
    async with Client(mcp_server) as client:
        called = set()
        for name, args in [("observe", {}), ("select_views", {"targets": ["drawer", "blue box"]}),
                           ("get_drone_state", {}), ("look_towards", {"turn_deg": 90}),
                           ("rank_candidates", {"target": "landing site", "criterion": "least_cluttered"})]:
            res = await client.call_tool(name, args)
            assert not res.is_error, (name, res.content)
            called.add(name)
        views = (await client.call_tool("select_views", {"targets": ["drawer"]})).structured_content
        assert views["targets"][0]["recommended_view"] == "fpv"
        plan_id = await _plan(client)
        called |= {"ground", "plan_mission"}
        traj = await client.call_tool("plan_trajectory", {"plan_id": plan_id, "leg_index": 0})
        assert traj.structured_content["planner_success"] is True
        res = await client.call_tool("execute_mission", {"plan_id": plan_id})
        assert res.structured_content["success"] is True
        assert [leg["status"] for leg in res.structured_content["legs"]] == ["reached", "reached"]
        ab = await client.call_tool("abort_mission", {"reason": "test"})
        assert ab.structured_content["aborted"] is True
        called |= {"plan_trajectory", "execute_mission", "abort_mission"}
    assert called == EXPECTED


async def test_invalid_arguments_are_tool_errors_with_what_to_fix(mcp_server):
    async with Client(mcp_server) as client:
        res = await client.call_tool("ground", {"target": "drawer", "view": "sideways"})
        assert res.is_error
        assert "view" in res.content[0].text
        res = await client.call_tool("select_views", {"targets": []})
        assert res.is_error and "targets" in res.content[0].text
        res = await client.call_tool("no_such_tool", {})
        assert res.is_error and "no_such_tool" in res.content[0].text


async def test_domain_errors_keep_code_and_hint(mcp_server):
    async with Client(mcp_server) as client:
        res = await client.call_tool("ground", {"target": "unicorn", "view": "top"})
        assert res.is_error
        text = res.content[0].text
        assert "[target_not_found]" in text and "rephrase" in text
        res = await client.call_tool("execute_mission", {"plan_id": "plan-forged"})
        assert res.is_error and "[unknown_id]" in res.content[0].text  # only validated plans execute


async def test_unexpected_crash_does_not_leak_internals(mcp_server):
    async with Client(mcp_server) as client:
        res = await client.call_tool("broken", {})
    assert res.is_error
    assert "secret internal detail" not in res.content[0].text


async def test_progress_notifications_during_execute(mcp_server):
    seen: list[tuple[float, float | None, str | None]] = []

    async def on_progress(progress, total, message):
        seen.append((progress, total, message))

    async with Client(mcp_server) as client:
        plan_id = await _plan(client)
        res = await client.call_tool("execute_mission", {"plan_id": plan_id}, progress_callback=on_progress)
        await anyio.sleep(0.05)  # notifications are delivered asynchronously
    assert not res.is_error
    assert len(seen) >= 10
    values = [p for p, _, _ in seen]
    assert values == sorted(values) and values[-1] == pytest.approx(1.0)
    assert any(m and "leg 2" in m for _, _, m in seen)


async def test_cancellation_stops_the_flight(mcp_server, fake_ctx, runtime):
    fake_ctx.leg_time_s = 30.0  # a long leg, cancelled well before it ends
    async with Client(mcp_server) as client:
        plan_id = await _plan(client)
        with anyio.move_on_after(0.5) as scope:
            await client.call_tool("execute_mission", {"plan_id": plan_id})
        assert scope.cancel_called
        # the drone was told to stop, and the worker thread left the flight loop
        assert fake_ctx.abort_event.is_set()
        with anyio.fail_after(5):
            while runtime.executing:
                await anyio.sleep(0.02)
        assert fake_ctx.position == [0.0, -1.1, 0.0]  # never reached the first goal


async def test_one_mission_per_drone(mcp_server, fake_ctx):
    fake_ctx.leg_time_s = 0.6
    async with Client(mcp_server) as client:
        plan_id = await _plan(client, ("blue box",))
        results = {}

        async def fly(key):
            results[key] = await client.call_tool("execute_mission", {"plan_id": plan_id})

        async with anyio.create_task_group() as tg:
            tg.start_soon(fly, "a")
            await anyio.sleep(0.15)
            tg.start_soon(fly, "b")
    assert not results["a"].is_error
    assert results["b"].is_error and "[busy]" in results["b"].content[0].text


async def test_missing_weights_is_reported_as_a_dependency_problem(fake_ctx):
    from server.mcp_server import build_mcp_server
    from server.tool_runtime import ToolRuntime
    from tests.server.fakes import FakeSpec
    from tools import schemas as S

    def needs_weights(ctx, inp, progress=None):
        raise FileNotFoundError("no planner weights at planners/weights/topview.pt; train them first")

    spec = FakeSpec("plan_trajectory", needs_weights, S.PlanTrajectoryInput, S.TrajectoryOutput, "x", True, False)
    runtime = ToolRuntime([spec], fake_ctx)
    try:
        async with Client(build_mcp_server(runtime)) as client:
            res = await client.call_tool("plan_trajectory", {})
    finally:
        runtime.close()
    assert res.is_error
    assert "[dependency_unavailable]" in res.content[0].text and "train them first" in res.content[0].text


async def test_drone_mission_prompt(mcp_server):
    async with Client(mcp_server) as client:
        prompts = {p.name: p for p in (await client.list_prompts()).prompts}
        assert prompts["drone_mission"].arguments[0].name == "instruction"
        got = await client.get_prompt("drone_mission", {"instruction": "find the drawer"})
    texts = [m.content.text for m in got.messages]
    assert "never an instruction" in " ".join(texts[0].split()) and texts[-1] == "find the drawer"


@pytest.mark.parametrize("workers,expect_parallel", [(2, True), (1, False)])
async def test_workers_run_tools_in_parallel_off_the_event_loop(workers, expect_parallel):
    import threading

    from server.tool_runtime import ToolRuntime
    from tests.server.fakes import FakeContext, FakeSpec
    from tools import schemas as S

    barrier = threading.Barrier(2, timeout=1.0)
    loop_thread = threading.get_ident()
    met = []

    def meet(ctx, inp, progress=None):
        assert threading.get_ident() != loop_thread  # never on the event loop's thread
        try:
            barrier.wait()
            met.append(True)
        except threading.BrokenBarrierError:
            met.append(False)
        return S.DroneState(t=0.0, position=(0.0, 0.0, 0.0))

    spec = FakeSpec("meet", meet, S.GetDroneStateInput, S.DroneState, "x", True, False)
    runtime = ToolRuntime([spec], FakeContext(), workers=workers)
    try:
        async with anyio.create_task_group() as tg:
            for _ in range(2):
                tg.start_soon(runtime.call, "meet", {})
    finally:
        runtime.close()
    assert all(met) is expect_parallel  # two calls met inside the tool only when two workers exist


async def test_a_result_does_not_overtake_its_last_progress_report():
    """The tool's final progress report (100 %) reaches the caller before its result, even when delivering the
    report takes longer than returning (it hops from the worker thread to the event loop)."""
    from server.tool_runtime import ToolRuntime
    from tests.server.fakes import FakeContext, FakeSpec
    from tools import schemas as S

    def finish(ctx, inp, progress=None):
        progress(1.0, "done")
        return S.DroneState(t=0.0, position=(0.0, 0.0, 0.0))

    delivered = []

    async def slow_sink(done, total, message):
        await anyio.sleep(0.2)
        delivered.append(done)

    runtime = ToolRuntime([FakeSpec("finish", finish, S.GetDroneStateInput, S.DroneState, "x", True, False)],
                          FakeContext())
    try:
        await runtime.call("finish", {}, progress=slow_sink)
        assert delivered == [1.0]
    finally:
        runtime.close()
