"""Issue #23 over MCP: the same strictness as REST (unknown arguments refused), finite numbers only, bounded
seeds, clean text; each refusal says what was wrong and nothing reaches the tool (or the drone)."""

from __future__ import annotations

import pytest
from mcp import Client

pytestmark = pytest.mark.anyio


async def _call(mcp_server, name, args):
    async with Client(mcp_server) as client:
        return await client.call_tool(name, args)


@pytest.mark.parametrize("target", [["Infinity", 0], ["NaN", 0], [0, "-Infinity"], ["1e999", 0], [5000, 0]])
async def test_look_towards_non_finite_target_never_turns_the_drone(mcp_server, fake_ctx, target):
    res = await _call(mcp_server, "look_towards", {"target_world": target})
    assert res.is_error and "target_world" in res.content[0].text
    assert fake_ctx.looks == 0


@pytest.mark.parametrize("name, args", [
    ("plan_trajectory", {"view": "top", "goal_world": [0.5, 0.5, 1.0], "seed": 2**64}),
    ("plan_trajectory", {"view": "top", "goal_world": [0.5, 0.5, 1.0], "seed": -1}),
    ("execute_mission", {"plan_id": "p-1", "seed": 2**64}),
])
async def test_seeds_beyond_what_the_planners_take_are_refused(mcp_server, name, args):
    res = await _call(mcp_server, name, args)
    assert res.is_error and "seed" in res.content[0].text


async def test_unknown_arguments_are_refused_as_rest_refuses_them(mcp_server, fake_ctx):
    res = await _call(mcp_server, "look_towards", {"turn_deg": 90, "geofence_zmax": 9})
    assert res.is_error
    assert "geofence_zmax" in res.content[0].text and "Extra inputs are not permitted" in res.content[0].text
    assert fake_ctx.looks == 0
    async with Client(mcp_server) as client:
        tools = (await client.list_tools()).tools
    assert all(t.input_schema.get("additionalProperties") is False for t in tools)


@pytest.mark.parametrize("target", ["blue\x1b[2Jbox", "blue \u202exob", "box\x00", "x" * 300])
async def test_tool_text_is_clean_and_bounded(mcp_server, target):
    res = await _call(mcp_server, "ground", {"target": target, "view": "top"})
    text = res.content[0].text
    assert res.is_error and "target" in text and ("control character" in text or "at most 200" in text), text
    assert "\x1b" not in res.content[0].text and "\u202e" not in res.content[0].text


async def test_valid_calls_still_work(mcp_server, fake_ctx):
    res = await _call(mcp_server, "look_towards", {"target_world": [1.0, 0.5]})
    assert not res.is_error, res.content
    assert fake_ctx.looks == 1
