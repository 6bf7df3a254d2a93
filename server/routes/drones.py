"""/drones: every drone this server flies, with its state, its current leg and its mission queue."""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter, HTTPException, status

from server.capabilities import HasDrone, InFleetSky, ReportsDroneState
from server.deps import AuthDep, FleetDep, ServiceDep
from server.fleet import drone_facts
from server.models import DronePublic, ErrorPublic

router = APIRouter(prefix="/drones", tags=["drone"], dependencies=[AuthDep])


def drone_summary(runtime: Any, queue: list[str], running: str | None) -> DronePublic:
    """One drone as ``GET /drones`` shows it: its state (None while its link has given none), whether a tool is
    moving it, its current leg (the latest flight it was given, while one flies), its reservation in the fleet's
    sky, its active missions (running first) and the one running on it (``running``), planning or flying."""
    ctx = runtime.context
    state, online, sky = None, False, None
    if isinstance(ctx, HasDrone):
        telemetry = ctx.drone.state()
        online = telemetry is not None and not telemetry.state_stale
        if telemetry is not None and isinstance(ctx, ReportsDroneState):
            state = ctx.drone_state().model_dump(mode="json")
    if isinstance(ctx, InFleetSky) and ctx.sky is not None:
        sky = ctx.sky.snapshot().get(runtime.drone_id)
    return DronePublic(state=state, **drone_facts(runtime.drone_id, online=online, executing=runtime.executing,
                                                  sky=sky, queue=queue, running=running))


@router.get("", response_model=list[DronePublic], summary="Every drone: state, current leg, mission queue")
async def list_drones(fleet: FleetDep, service: ServiceDep):
    queues, running = service.active()
    return await asyncio.gather(*(asyncio.to_thread(drone_summary, r, queues[r.drone_id], running.get(r.drone_id))
                                  for r in fleet))


@router.get("/{drone_id}", response_model=DronePublic, summary="One drone: state, current leg, mission queue",
            responses={404: {"model": ErrorPublic, "description": "no such drone"}})
async def get_drone(drone_id: str, fleet: FleetDep, service: ServiceDep):
    if drone_id not in fleet:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no drone {drone_id!r}; this server flies "
                                                       f"{', '.join(fleet.ids)}")
    queues, running = service.active()
    return await asyncio.to_thread(drone_summary, fleet.runtime(drone_id), queues[drone_id], running.get(drone_id))
