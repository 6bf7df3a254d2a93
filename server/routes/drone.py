"""/drone/state and /drone/state/stream: the drone's state now, and as server-sent events (for the dashboard)."""

from __future__ import annotations

import asyncio
import json
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Request, status
from fastapi.responses import StreamingResponse

from server.deps import AuthDep, RuntimeDep
from server.models import ErrorPublic

router = APIRouter(prefix="/drone", tags=["drone"], dependencies=[AuthDep])


def _state(runtime) -> dict:
    ctx = runtime.context
    get = getattr(ctx, "drone_state", None)
    if ctx is None or not callable(get):
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "no drone state available yet; retry in a moment")
    s = get()
    data = s.model_dump(mode="json") if hasattr(s, "model_dump") else dict(s)
    data["executing"] = runtime.executing
    return data


@router.get("/state", summary="The drone's current state (position, velocity, yaw, mode, link) and whether it "
                              "is executing a mission",
            responses={503: {"model": ErrorPublic, "description": "no drone state yet"}})
async def drone_state(runtime: RuntimeDep):
    return await asyncio.to_thread(_state, runtime)


@router.get("/state/stream", summary="The drone's state as server-sent events",
            responses={200: {"content": {"text/event-stream": {}}}})
async def drone_state_stream(request: Request, runtime: RuntimeDep,
                             hz: Annotated[float, Query(gt=0, le=20, allow_inf_nan=False)] = 5.0):
    async def events():
        while not await request.is_disconnected():
            try:
                data = await asyncio.to_thread(_state, runtime)
                yield f"event: state\ndata: {json.dumps(data)}\n\n"
            except HTTPException as exc:
                yield f"event: unavailable\ndata: {json.dumps({'detail': exc.detail})}\n\n"
            await asyncio.sleep(1.0 / hz)

    return StreamingResponse(events(), media_type="text/event-stream", headers={"Cache-Control": "no-store"})
