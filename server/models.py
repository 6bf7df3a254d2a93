"""REST request/response models, suffixed by role: ``...Create`` (request body), ``...Public`` (response)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

MissionStatus = Literal["queued", "running", "succeeded", "failed", "aborted", "interrupted"]
AgentName = Literal["auto", "claude", "offline"]


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class MissionCreate(_Body):
    instruction: str = Field(min_length=1, max_length=2000,
                             description="what to do, e.g. 'find the drawer and the blue box'")
    agent: AgentName = Field(default="auto", description="'auto' = Claude when ANTHROPIC_API_KEY is set, else offline")
    scenario: str | None = Field(default=None, max_length=200,
                                 description="simulated scenario to load first (name or file); None = keep the "
                                             "current world")
    seed: int | None = Field(default=None, ge=0, le=2**31 - 1, description="seed of that world; None = keep")
    drone_id: str | None = Field(default=None, max_length=64, description="drone to fly; default the server's")


class EventPublic(BaseModel):
    seq: int
    t: float
    kind: str = Field(description="parsed | tool_call | progress | tool_result | assistant | started | finished | ...")
    data: dict[str, Any]


class MissionSummary(BaseModel):
    id: str
    status: MissionStatus
    instruction: str
    agent: str
    drone_id: str
    created_at: float
    updated_at: float


class MissionPublic(MissionSummary):
    scenario: str | None = None
    seed: int | None = None
    session_id: str | None = None
    plan: dict[str, Any] | None = Field(default=None, description="the accepted mission plan (plan_mission)")
    result: dict[str, Any] | None = Field(default=None, description="the flight result (execute_mission)")
    reply: str | None = Field(default=None, description="the agent's answer to the user")
    error: str | None = None
    usage: dict[str, Any] | None = Field(default=None, description="LLM turns and token use")
    events: list[EventPublic] = Field(default_factory=list)
    artifacts: list[str] = Field(default_factory=list, description="names for GET /missions/{id}/artifacts/{name}")


class MissionList(BaseModel):
    missions: list[MissionSummary]
    total: int


class ChatCreate(_Body):
    message: str = Field(min_length=1, max_length=2000, description="the user's message, e.g. 'find the drawer'")
    session_id: str | None = Field(default=None, max_length=64, description="continue this session; None = new")
    agent: AgentName = Field(default="auto", description="agent of a new session")


class ChatPublic(BaseModel):
    session_id: str
    mission_id: str
    status: MissionStatus
    reply: str
    turns: int = Field(description="user messages in the session so far")


class AbortCreate(_Body):
    reason: str = Field(default="user request", max_length=500)


class HealthPublic(BaseModel):
    status: Literal["ok"] = "ok"
    version: str
    drone_id: str
    executing: bool
    world: dict[str, Any]
    tools: list[str]
    agents: list[str]
