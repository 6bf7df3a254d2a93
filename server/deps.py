"""FastAPI dependencies, as named aliases (``StoreDep``, ``ServiceDep``, ...)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Query, Request, status

from server.auth import token_matches
from server.fleet import Fleet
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


def get_fleet(request: Request) -> Fleet:
    return request.app.state.fleet


def get_runtime(request: Request, drone: Annotated[str | None, Query(
        max_length=32, description="which drone (GET /drones lists them); may be left out with one drone")] = None
                ) -> ToolRuntime:
    """The runtime of the drone a request names (``?drone=``): 404 for one this server does not fly, 422 when
    several could be meant."""
    from server.fleet import UnknownDrone

    fleet: Fleet = request.app.state.fleet
    try:
        return fleet.runtime(drone)
    except UnknownDrone as exc:
        code = status.HTTP_422_UNPROCESSABLE_CONTENT if drone is None else status.HTTP_404_NOT_FOUND
        raise HTTPException(code, str(exc)) from None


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
FleetDep = Annotated[Fleet, Depends(get_fleet)]
AuthDep = Depends(require_token)
