"""The tool runtime serves one drone across world swaps: it owns that drone's lease and hands it to every
context it runs, so a mission that swaps worlds keeps its place and its flight slot."""

from __future__ import annotations

from server.tool_runtime import ToolRuntime
from tests.server.fakes import FAKE_TOOLS, FakeContext


def test_the_runtime_keeps_the_drone_lease_across_a_world_swap():
    first, second = FakeContext(), FakeContext()
    runtime = ToolRuntime(FAKE_TOOLS, first)
    try:
        assert first.lease is runtime.lease
        runtime.reset(second)
        assert second.lease is runtime.lease and second.abort_event is first.abort_event
    finally:
        runtime.close()
