"""/healthz: liveness and what this server offers (no token needed, reveals no mission data)."""

from __future__ import annotations

from fastapi import APIRouter

from server.deps import RuntimeDep, ServiceDep, SettingsDep
from server.models import HealthPublic

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=HealthPublic)
async def healthz(runtime: RuntimeDep, service: ServiceDep, settings: SettingsDep):
    from server.mcp_server import _version

    agents = ["offline"] + (["claude"] if settings.claude_enabled() else [])
    return HealthPublic(version=_version(), drone_id=runtime.drone_id, executing=runtime.executing,
                        world=service.world.model_dump(), tools=list(runtime.tools), agents=agents)
