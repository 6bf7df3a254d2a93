"""A real MCP client over streamable HTTP against the FastAPI app on a running uvicorn (loopback, free port)."""

from __future__ import annotations

import httpx2
import pytest
from mcp import Client, MCPError
from mcp.client.streamable_http import streamable_http_client
from mcp_types import ImageContent

from server.app import create_app
from tests.server.conftest import TOKEN, RunningServer, free_port, make_settings
from tests.server.fakes import FAKE_TOOLS, FakeContext

pytestmark = pytest.mark.anyio


@pytest.fixture
def http_server(tmp_path):
    app = create_app(make_settings(tmp_path), tools=FAKE_TOOLS, context=FakeContext())
    with RunningServer(app, free_port()) as srv:
        yield srv


def _leaves(exc: BaseException) -> list[BaseException]:
    if isinstance(exc, BaseExceptionGroup):
        return [leaf for e in exc.exceptions for leaf in _leaves(e)]
    return [exc]


def _client(url: str, token: str | None = TOKEN) -> Client:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    http = httpx2.AsyncClient(headers=headers, timeout=httpx2.Timeout(30, read=60))
    return Client(streamable_http_client(f"{url}/mcp", http_client=http))


async def test_tools_over_streamable_http(http_server):
    async with _client(http_server.url) as client:
        tools = {t.name: t for t in (await client.list_tools()).tools}
        assert tools["execute_mission"].annotations.destructive_hint is True
        obs = await client.call_tool("observe", {})
        assert len([b for b in obs.content if isinstance(b, ImageContent)]) == 2
        g = await client.call_tool("ground", {"target": "blue box", "view": "top"})
        gid = g.structured_content["candidates"][0]["grounding_id"]
        plan = await client.call_tool("plan_mission", {"targets": [{"target": "blue box", "grounding_id": gid}]})
        seen = []

        async def on_progress(progress, total, message):
            seen.append(progress)

        res = await client.call_tool("execute_mission", {"plan_id": plan.structured_content["plan_id"]},
                                     progress_callback=on_progress)
        assert res.structured_content["success"] is True
        assert seen and seen[-1] == pytest.approx(1.0)
        bad = await client.call_tool("ground", {"target": "unicorn", "view": "top"})
        assert bad.is_error and "target_not_found" in bad.content[0].text


async def test_mcp_http_requires_token(http_server):
    async with httpx2.AsyncClient() as http:
        r = await http.post(f"{http_server.url}/mcp", json={"jsonrpc": "2.0", "id": 1, "method": "tools/list"},
                            headers={"accept": "application/json, text/event-stream"})
        assert r.status_code == 401
        r = await http.post(f"{http_server.url}/mcp", json={"jsonrpc": "2.0", "id": 1, "method": "tools/list"},
                            headers={"accept": "application/json, text/event-stream",
                                     "authorization": "Bearer not-the-token"})
        assert r.status_code == 401
    with pytest.raises(BaseExceptionGroup) as info:  # the SDK wraps the refused request in task groups
        async with _client(http_server.url, token=None) as client:
            await client.list_tools()
    assert any(isinstance(e, MCPError) for e in _leaves(info.value))
