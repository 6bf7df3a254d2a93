"""Schema-driven and property-based fuzzing, bounded for ``make test`` (``bench fuzz`` is the long run).

- every REST operation of the OpenAPI schema through schemathesis against a real uvicorn on loopback: no 5xx,
  every answer matches the schema, no file opened outside the allowed folders;
- every MCP tool's input model through hypothesis (plausible values mixed with NaN, "Infinity", 2^64, lone
  surrogates, control characters, unknown arguments): nothing but a refusal escapes, and nothing non-finite
  or unclean reaches a tool.
"""

from __future__ import annotations

from bench.fuzz import Tally, fuzz_rest, fuzz_tools


def test_every_route_answers_without_5xx_and_matches_its_schema():
    tally = Tally()
    per_route = fuzz_rest(4, tally)
    assert {"POST /missions", "GET /missions", "GET /missions/{mission_id}/events", "POST /chat",
            "POST /missions/{mission_id}/abort", "GET /observations/{view}.png"} <= set(per_route)
    assert tally.counts["rest_hostile_requests"] > 0
    assert not tally.failures, tally.failures


def test_every_tool_input_model_refuses_hostile_arguments():
    tally = Tally()
    per_tool = fuzz_tools(20, tally)
    assert len(per_tool) == 11 and all(n >= 20 for n in per_tool.values()), per_tool
    assert tally.counts["mcp_calls_reaching_tool"] > 0  # plausible arguments do get through
    assert not tally.failures, tally.failures
