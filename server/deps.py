"""FastAPI dependencies, as named aliases (``StoreDep``, ``ServiceDep``, ...)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Request, status

from server.auth import token_matches
from server.missions import MissionService
from server.settings import Settings
from server.store import MissionStore
from server.tool_runtime import ToolRuntime


def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings


def get_store(request: Request) -> MissionStore:
    return request.app.state.store


def get_service(request: Request) -> MissionService:
    return request.app.state.service


def get_runtime(request: Request) -> ToolRuntime:
    return request.app.state.runtime


def require_token(request: Request) -> None:
    expected = request.app.state.settings.token()
    if not token_matches(request.headers.get("authorization"), expected):
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            detail="missing or wrong bearer token; send 'Authorization: Bearer <AD_API_TOKEN>'",
                            headers={"WWW-Authenticate": 'Bearer realm="agentic-diffusion"'})


SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
StoreDep = Annotated[MissionStore, Depends(get_store)]
ServiceDep = Annotated[MissionService, Depends(get_service)]
RuntimeDep = Annotated[ToolRuntime, Depends(get_runtime)]
AuthDep = Depends(require_token)
