"""/healthz: liveness and what this server offers (no token needed, reveals no mission data)."""

from __future__ import annotations

from fastapi import APIRouter

from server.deps import FleetDep, ServiceDep, SettingsDep
from server.models import HealthPublic

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=HealthPublic)
async def healthz(fleet: FleetDep, service: ServiceDep, settings: SettingsDep):
    from server.mcp_server import _version

    agents = ["offline"] + (["claude"] if settings.claude_enabled() else [])
    return HealthPublic(version=_version(), drone_id=fleet.lead.drone_id, drones=fleet.ids,
                        executing=bool(fleet.executing()), world=service.world.model_dump(),
                        tools=list(fleet.lead.tools), agents=agents)
