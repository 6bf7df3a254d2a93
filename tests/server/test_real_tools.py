"""The server with the real tools (tools.registry.TOOLS) on the simulated world: stdio transport in a subprocess,
the in-memory client, REST images, and whole missions with the offline agent when the trained weights exist."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import httpx
import pytest
from mcp import Client, StdioServerParameters
from mcp_types import ImageContent

from server.agents.base import ToolSession
from server.agents.offline import OfflineAgent
from server.app import create_app
from server.mcp_server import build_mcp_server
from server.tool_runtime import ToolRuntime
from server.world import WorldSpec, build_context
from tests.server.conftest import TOKEN, RunningServer, free_port, make_settings

REPO = Path(__file__).resolve().parents[2]
DETECTOR = REPO / "tools" / "weights" / "offline_detector.pt"
PLANNERS = [REPO / "planners" / "weights" / f"{n}.pt" for n in ("topview", "fpv")]
needs_weights = pytest.mark.skipif(
    not DETECTOR.exists() or not all(p.exists() for p in PLANNERS),
    reason=f"trained weights not committed yet: need {DETECTOR.relative_to(REPO)} and "
           f"{', '.join(str(p.relative_to(REPO)) for p in PLANNERS)}")


@pytest.fixture(scope="module")
def real_ctx():
    ctx = build_context(WorldSpec(scenario="scenario1", seed=0))
    yield ctx
    ctx.close()


@pytest.fixture(scope="module")
def real_server(real_ctx):
    from tools.registry import TOOLS

    runtime = ToolRuntime(TOOLS, real_ctx, workers=2)
    yield build_mcp_server(runtime)
    runtime.close()


@pytest.mark.anyio
async def test_stdio_transport_serves_the_real_tools():
    params = StdioServerParameters(command=sys.executable, args=["-m", "server.cli", "mcp", "--scenario", "scenario1"],
                                   cwd=str(REPO))
    async with Client(params) as client:
        tools = {t.name: t for t in (await client.list_tools()).tools}
        assert set(tools) == {"observe", "select_views", "look_towards", "ground", "rank_candidates", "plan_mission",
                              "plan_trajectory", "execute_mission", "get_drone_state", "return_home", "abort_mission"}
        assert tools["execute_mission"].annotations.destructive_hint is True
        assert tools["look_towards"].annotations.destructive_hint is True
        obs = await client.call_tool("observe", {})
        assert not obs.is_error, obs.content
        assert len([b for b in obs.content if isinstance(b, ImageContent)]) == 2
        state = await client.call_tool("get_drone_state", {})
        x, y, _ = state.structured_content["position"]
        assert abs(x - 0.0) < 0.3 and abs(y + 1.1) < 0.3  # scenario 1's start, jittered by the trial


@pytest.mark.anyio
async def test_in_memory_real_observe_and_errors(real_server):
    async with Client(real_server) as client:
        obs = await client.call_tool("observe", {"refresh": True})
        assert {v["view"] for v in obs.structured_content["views"]} == {"fpv", "top"}
        assert obs.structured_content["tracked_objects"]
        bad = await client.call_tool("execute_mission", {"plan_id": "plan-forged"})
        assert bad.is_error and "plan" in bad.content[0].text  # only a validated plan can fly


def test_rest_observation_png_from_the_simulator(tmp_path, real_ctx):
    from tools.registry import TOOLS

    app = create_app(make_settings(tmp_path), tools=TOOLS, context=real_ctx)
    with RunningServer(app, free_port()) as srv:
        r = httpx.get(f"{srv.url}/observations/top.png", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30)
        assert r.status_code == 200 and r.content[:4] == b"\x89PNG"
        import cv2
        import numpy as np

        img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
        assert img.ndim == 3 and img.std() > 5  # a rendered scene, not a blank image


@needs_weights
@pytest.mark.anyio
async def test_offline_agent_flies_a_real_mission(real_server):
    """The whole chain on scenario 1: detector, view selection, mission plan, diffusion planner (or the tools' A*
    fallback when its sample is rejected), zenoh link, onboard NMPC, simulated vehicle. Whether every paper target
    is detected, and how often the diffusion sample is used, are the detector's and planners' benchmarks."""
    async with Client(real_server) as client:
        out = await OfflineAgent().run("fly to the blue box", ToolSession(client))
    assert out.plan is not None, out.reply
    assert [leg["target"] for leg in out.plan["legs"]] == ["blue box"] and out.plan["legs"][0]["view"] == "top"
    assert out.result is not None, out.reply
    assert out.success, out.reply
    leg = out.result["legs"][0]
    assert leg["status"] == "reached" and leg["flown"]["final_distance_m"] <= 0.25
    assert [c.name for c in out.tool_calls] == ["observe", "select_views", "ground", "plan_mission",
                                                "plan_trajectory", "execute_mission"]


@pytest.mark.anyio
async def test_cancelling_a_real_flight_makes_the_drone_hover():
    """Real tools, real zenoh link and onboard NMPC. The diffusion weights are not needed here: the planner loader
    reports them unavailable, so the leg flies the tools' A* fallback (recorded as a planner failure)."""
    import anyio

    from sim.scenario import load_scenario
    from tools.errors import DependencyUnavailable
    from tools.registry import TOOLS
    from tools.simulated import simulated_context

    def no_weights(name):
        raise DependencyUnavailable(f"{name} weights not loaded in this test")

    trial = load_scenario("scenario1").trial(0)
    ctx = simulated_context(trial.scene, seed=0, drone_start=tuple(trial.drone_start), planner_loader=no_weights)
    runtime = ToolRuntime(TOOLS, ctx, workers=2)
    try:
        async with Client(build_mcp_server(runtime)) as client:
            g = await client.call_tool("ground", {"target": "blue box", "view": "top"})
            assert not g.is_error, g.content
            gid = g.structured_content["candidates"][0]["grounding_id"]
            plan = await client.call_tool("plan_mission", {"targets": [{"target": "blue box", "view": "top",
                                                                        "grounding_id": gid}]})
            airborne = anyio.Event()

            async def on_progress(p, total, message):
                # the leg monitor reports the distance once the drone flies; cancel while plenty is left (the
                # simulated clock runs ~8x real time, so a fixed wall-clock wait could outlast the leg)
                m = re.search(r"([0-9.]+) m to go", message or "")
                if m and float(m.group(1)) > 1.0:
                    airborne.set()

            async with anyio.create_task_group() as tg:
                async def fly():
                    await client.call_tool("execute_mission", {"plan_id": plan.structured_content["plan_id"]},
                                           progress_callback=on_progress)

                tg.start_soon(fly)
                with anyio.fail_after(60):
                    await airborne.wait()
                tg.cancel_scope.cancel()  # the MCP request is cancelled mid-flight
            with anyio.fail_after(10):
                while runtime.executing:
                    await anyio.sleep(0.05)
            await anyio.sleep(1.5)
            state = ctx.drone_state()
            assert state.mode in ("hover", "hold") and state.speed < 0.4
            goal = plan.structured_content["legs"][0]["goal_world"]
            to_goal = ((state.position[0] - goal[0]) ** 2 + (state.position[1] - goal[1]) ** 2) ** 0.5
            assert state.position[2] > 0.5 and to_goal > 0.3  # holding mid-air, short of the goal
            assert runtime.executing is False  # the drone is free for the next mission
    finally:
        runtime.close()
        ctx.close()
