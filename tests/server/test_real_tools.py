"""The server with the real tools (tools.registry.TOOLS) on the simulated world: stdio transport in a subprocess,
the in-memory client, REST images, and whole missions with the offline agent when the trained weights exist."""

from __future__ import annotations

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
        assert set(tools) == {"observe", "select_views", "ground", "rank_candidates", "plan_mission",
                              "plan_trajectory", "execute_mission", "get_drone_state", "abort_mission"}
        assert tools["execute_mission"].annotations.destructive_hint is True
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
@pytest.mark.parametrize("instruction", ["find the drawer and the blue box."])
async def test_offline_agent_flies_a_real_mission(real_server, instruction):
    async with Client(real_server) as client:
        out = await OfflineAgent().run(instruction, ToolSession(client))
    assert out.plan is not None, out.reply
    assert out.result is not None, out.reply
    assert out.success, out.reply
