"""What every agent shares: the MCP tool session it acts through, its outcome, and its event sink.

Both agents (Claude, offline) reach the drone only through MCP tool calls to our ``MCPServer`` over an in-memory
``mcp.Client``, exactly what an external MCP client would do. Every call and its result becomes an event.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Protocol

from mcp import Client
from mcp_types import CallToolResult, ImageContent, TextContent
from pydantic import BaseModel, Field, PrivateAttr

EventSink = Callable[[str, dict[str, Any]], None]


def _noop(kind: str, data: dict[str, Any]) -> None:
    return None


class ToolCallRecord(BaseModel):
    name: str
    arguments: dict[str, Any]
    is_error: bool
    duration_s: float
    error: str | None = None


class Usage(BaseModel):
    iterations: int = 0
    input_tokens: int = 0
    output_tokens: int = 0
    cache_read_input_tokens: int = 0
    cache_creation_input_tokens: int = 0


class AgentOutcome(BaseModel):
    """The result of running one instruction."""

    agent: str
    instruction: str
    success: bool = Field(description="the mission flew and every leg reached its target")
    reply: str = Field(description="what the agent tells the user")
    targets: list[str] = Field(default_factory=list)
    plan: dict[str, Any] | None = Field(default=None, description="plan_mission's accepted plan")
    result: dict[str, Any] | None = Field(default=None, description="execute_mission's result")
    groundings: list[dict[str, Any]] = Field(default_factory=list, description="ground/rank outputs used")
    trajectories: list[dict[str, Any]] = Field(default_factory=list, description="plan_trajectory previews")
    observation: dict[str, Any] | None = None
    tool_calls: list[ToolCallRecord] = Field(default_factory=list)
    usage: Usage = Field(default_factory=Usage)
    history: list[Any] = Field(default_factory=list, description="conversation to continue from (chat)")
    error: str | None = None
    # (plan, result) of the missions flown for this request so far, and the accepted plan not yet flown
    _flown: list[tuple[dict[str, Any], dict[str, Any]]] = PrivateAttr(default_factory=list)
    _pending_plan: dict[str, Any] | None = PrivateAttr(default=None)

    def record_plan(self, plan: dict[str, Any]) -> None:
        """An accepted plan_mission output. A plan accepted after a flown one is a follow-up mission of the same
        request (a target found only from where the first mission left the drone): ``plan`` then shows the legs
        of every mission, numbered in flight order, and ``plan_ids`` lists the plans."""
        self._pending_plan = plan
        self.plan = concatenated([p for p, _ in self._flown] + [plan])

    def record_result(self, result: dict[str, Any]) -> None:
        """An execute_mission output; ``result`` then covers every mission flown for this request."""
        self._flown.append((self._pending_plan or {"legs": []}, result))
        self._pending_plan = None
        self.result = concatenated([r for _, r in self._flown])
        self.success = bool(self.result.get("success"))


def concatenated(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Plans or mission results of consecutive missions as one: legs appended and renumbered in flight order,
    success only when every mission succeeded, durations added, messages joined."""
    if len(records) == 1:
        return records[0]
    out = dict(records[-1])
    legs: list[dict[str, Any]] = []
    for r in records:
        legs += [dict(leg, index=len(legs) + i) for i, leg in enumerate(r.get("legs", []))]
    out["legs"] = legs
    out["plan_ids"] = [r.get("plan_id") for r in records]
    for key, join in (("success", all), ("accepted", all), ("collided", any)):
        if key in out:
            out[key] = join(bool(r.get(key)) for r in records)
    if "duration_s" in out:
        out["duration_s"] = sum(float(r.get("duration_s") or 0.0) for r in records)
    for key in ("message", "order_reason"):
        if key in out:
            out[key] = "; then: ".join(str(r[key]) for r in records if r.get(key))
    return out


class ToolCallResult(BaseModel):
    name: str
    is_error: bool
    structured: dict[str, Any] | None
    text: str
    images: list[tuple[str, str]] = Field(default_factory=list, description="(mime type, base64 data)")


class ToolSession:
    """Calls MCP tools and records them: one per agent run.

    ``drones``: the drones this mission may fly (its leases), in the server's order. A call without a ``drone``
    argument goes to the mission's drone when it has one; a call naming a drone outside the mission is refused
    here, without reaching the server (that drone belongs to another mission's queue). ``for_drone(d)`` is the
    same session addressed to one drone (the offline agent flies each drone's share through one).
    """

    def __init__(self, client: Client, on_event: EventSink | None = None, *, drones: list[str] | None = None,
                 calls: list[ToolCallRecord] | None = None, drone: str | None = None) -> None:
        self.client = client
        self.on_event = on_event or _noop
        self.drones = list(drones or [])
        self.calls: list[ToolCallRecord] = [] if calls is None else calls
        self.drone = drone or (self.drones[0] if len(self.drones) == 1 else None)

    def for_drone(self, drone: str) -> ToolSession:
        """This session with every call addressed to ``drone`` (one of the mission's), sharing its call record."""
        if self.drones and drone not in self.drones:
            raise ValueError(f"drone {drone} is not one of this mission's ({', '.join(self.drones)})")
        return ToolSession(self.client, self.on_event, drones=self.drones, calls=self.calls, drone=drone)

    async def list_tools(self):
        return (await self.client.list_tools()).tools

    async def call(self, name: str, arguments: dict[str, Any]) -> ToolCallResult:
        arguments = dict(arguments)
        if self.drone is not None:
            arguments.setdefault("drone", self.drone)
        self.on_event("tool_call", {"name": name, "arguments": arguments})
        t0 = time.perf_counter()
        target = arguments.get("drone")
        if self.drones and target is not None and target not in self.drones:
            out = ToolCallResult(name=name, is_error=True, structured=None,
                                 text=f"[unknown_drone] this mission flies {', '.join(self.drones)}; {target} is not "
                                      "one of them (another mission may hold it)")
        else:
            async def progress(done: float, total: float | None, message: str | None) -> None:
                self.on_event("progress", {"tool": name, "progress": done, "total": total, "message": message,
                                           **({"drone": target} if target else {})})

            result: CallToolResult = await self.client.call_tool(name, arguments, progress_callback=progress)
            out = convert_result(name, result)
        dt = time.perf_counter() - t0
        self.calls.append(ToolCallRecord(name=name, arguments=arguments, is_error=out.is_error, duration_s=dt,
                                         error=out.text if out.is_error else None))
        self.on_event("tool_result", {"name": name, "is_error": out.is_error, "duration_s": round(dt, 4),
                                      "result": out.structured if not out.is_error else None,
                                      "error": out.text if out.is_error else None,
                                      "images": [m for m, _ in out.images],
                                      **({"drone": target} if target else {})})
        return out


def convert_result(name: str, result: CallToolResult) -> ToolCallResult:
    texts: list[str] = []
    images: list[tuple[str, str]] = []
    for block in result.content:
        if isinstance(block, TextContent):
            texts.append(block.text)
        elif isinstance(block, ImageContent):
            images.append((block.mime_type, block.data))
    return ToolCallResult(name=name, is_error=bool(result.is_error), structured=result.structured_content,
                          text="\n".join(texts), images=images)


class Agent(Protocol):
    name: str

    async def run(self, instruction: str, session: ToolSession, *, history: list[Any] | None = None) -> AgentOutcome:
        ...
