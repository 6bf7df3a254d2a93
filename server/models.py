"""REST request/response models, suffixed by role: ``...Create`` (request body), ``...Public`` (response)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import AliasChoices, BaseModel, Field, computed_field

from world.validation import FINITE, DroneId, Identifier, ScenarioName, Seed, Text

MissionStatus = Literal["queued", "running", "succeeded", "failed", "aborted", "interrupted"]
AgentName = Literal["auto", "claude", "offline"]


class _Body(BaseModel):
    """A request body: unknown fields, NaN/inf and control characters are refused (world.validation)."""

    model_config = FINITE


class MissionCreate(_Body):
    instruction: Text = Field(min_length=1, max_length=2000,
                             description="what to do, e.g. 'find the drawer and the blue box'")
    agent: AgentName = Field(default="auto", description="'auto' = Claude when ANTHROPIC_API_KEY is set, else offline")
    scenario: ScenarioName | None = Field(
        default=None, description="simulated scenario to load first, by name: a built-in one (e.g. 'scenario1') "
                                  "or a file <name>.yaml in the server's AD_SCENARIO_DIR; None = keep the current "
                                  "world")
    seed: Seed | None = Field(default=None, description="seed of that world (0 … 2^31-1); None = keep")
    drone_id: DroneId | None = Field(default=None, validation_alias=AliasChoices("drone", "drone_id"),
                                     description="the drone to fly ('drone' or 'drone_id'; GET /drones lists them); "
                                                 "default: the only drone, or on a fleet the drones the "
                                                 "instruction names, else every free drone (several targets are "
                                                 "split among them)")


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
    drone_id: str = Field(description="the mission's drones, comma-separated (one for most missions)")
    created_at: float
    updated_at: float

    @computed_field
    @property
    def drones(self) -> list[str]:
        return self.drone_id.split(",")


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
    message: Text = Field(min_length=1, max_length=2000, description="the user's message, e.g. 'find the drawer'")
    session_id: Identifier | None = Field(default=None, description="continue this session; None = new")
    agent: AgentName = Field(default="auto", description="agent of a new session")


class ChatPublic(BaseModel):
    session_id: str
    mission_id: str
    status: MissionStatus
    reply: str
    turns: int = Field(description="user messages in the session so far")


class AbortCreate(_Body):
    reason: Text = Field(default="user request", max_length=500)


class ErrorPublic(BaseModel):
    """A refusal: what was wrong and what to try."""

    detail: str


class FieldErrorPublic(BaseModel):
    loc: list[str | int] = Field(description="where, e.g. ['body', 'seed']")
    msg: str = Field(description="what was wrong (the rejected value is never echoed)")
    type: str


class RefusalPublic(BaseModel):
    """422: the fields that were wrong, or (a request that validated but cannot run as asked) one sentence."""

    detail: list[FieldErrorPublic] | str


# The documented 422 of routes whose refusal may also be a sentence (unknown scenario, agent or drone).
REFUSED = {422: {"model": RefusalPublic, "description": "invalid fields, or a request that cannot run as asked"}}


class DronePublic(BaseModel):
    id: str
    online: bool = Field(description="its onboard node's state is fresh")
    executing: bool = Field(description="a tool is moving it now")
    state: dict[str, Any] | None = Field(default=None, description="position, velocity, yaw, mode, link")
    leg: dict[str, Any] | None = Field(default=None, description="the path it is flying now, if any")
    sky: dict[str, Any] | None = Field(default=None, description="its reservation in the fleet's sky (none, "
                                                                 "parked point, landing, path, or lost) and whom "
                                                                 "it waits for")
    queue: list[str] = Field(default_factory=list, description="its active missions, running first")
    mission: str | None = Field(default=None, description="the mission running on it now (planning or flying)")


class HealthPublic(BaseModel):
    status: Literal["ok"] = "ok"
    version: str
    drone_id: str = Field(description="the first drone (the only one, on most servers)")
    drones: list[str] = Field(default_factory=list, description="every drone this server flies")
    executing: bool = Field(description="a tool is moving some drone")
    world: dict[str, Any]
    tools: list[str]
    agents: list[str]
