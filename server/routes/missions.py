"""/missions: submit, list, read, abort, artefacts."""

from __future__ import annotations

import asyncio
import json
from typing import Annotated

from fastapi import APIRouter, Header, HTTPException, Query, Request, status
from fastapi.responses import FileResponse, JSONResponse, StreamingResponse

from server.deps import AuthDep, ServiceDep, StoreDep
from server.missions import AgentUnavailable, DroneOffline, MissionNotActive, MissionNotFound
from server.models import (
    REFUSED,
    AbortCreate,
    ErrorPublic,
    EventPublic,
    MissionCreate,
    MissionList,
    MissionPublic,
    MissionStatus,
    MissionSummary,
)
from server.report import ARTIFACT_NAME
from server.store import ACTIVE, IdempotencyConflict, MissionRecord
from world.validation import SQLITE_INT_MAX

router = APIRouter(prefix="/missions", tags=["missions"], dependencies=[AuthDep])

NOT_FOUND = {404: {"model": ErrorPublic, "description": "no such mission"}}
# Positions SQLite can bind: a larger offset would raise OverflowError inside the query (a 500).
Position = Annotated[int, Query(ge=0, le=SQLITE_INT_MAX)]

IdempotencyKey = Annotated[str | None, Header(alias="Idempotency-Key", max_length=200,
                                              description="repeat a POST safely: the same key returns the same "
                                                          "mission")]


def _public(rec: MissionRecord, service, *, events: bool = True) -> MissionPublic:
    data = rec.model_dump(exclude={"request", "idempotency_key"})
    evs = [EventPublic(**e.model_dump()) for e in service.store.events(rec.id)] if events else []
    return MissionPublic(**data, events=evs, artifacts=service.artifacts(rec.id))


@router.post("", status_code=status.HTTP_202_ACCEPTED, response_model=MissionPublic,
             summary="Submit a mission (runs in the background)",
             responses={200: {"model": MissionPublic, "description": "the mission an Idempotency-Key already made"},
                        409: {"model": ErrorPublic, "description": "Idempotency-Key used for another request, "
                                                                   "or the drone is offline"},
                        **REFUSED})
async def create_mission(body: MissionCreate, service: ServiceDep, idempotency_key: IdempotencyKey = None):
    try:
        rec, created = await service.submit(body, idempotency_key=idempotency_key)
    except IdempotencyConflict as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    except AgentUnavailable as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from None
    except DroneOffline as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    public = _public(rec, service)
    headers = {"Location": f"/missions/{rec.id}"}
    # A repeated key answers 200 with the original mission instead of starting another flight.
    code = status.HTTP_202_ACCEPTED if created else status.HTTP_200_OK
    return JSONResponse(public.model_dump(mode="json"), status_code=code, headers=headers)


@router.get("", response_model=MissionList, summary="List missions, newest first")
async def list_missions(store: StoreDep, limit: Annotated[int, Query(ge=1, le=500)] = 50, offset: Position = 0,
                        status_: Annotated[MissionStatus | None, Query(alias="status")] = None):
    recs = store.list_missions(limit=limit, offset=offset, status=status_)
    return MissionList(missions=[MissionSummary(**r.model_dump(include=set(MissionSummary.model_fields)))
                                 for r in recs], total=store.count_missions(status=status_))


@router.get("/{mission_id}", response_model=MissionPublic, summary="A mission: status, plan, events, result",
            responses=NOT_FOUND)
async def get_mission(mission_id: str, service: ServiceDep):
    rec = service.store.get_mission(mission_id)
    if rec is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no mission {mission_id!r}")
    return _public(rec, service)


@router.get("/{mission_id}/events", response_model=list[EventPublic], summary="Events after a sequence number",
            responses=NOT_FOUND)
async def mission_events(mission_id: str, store: StoreDep, after: Position = 0):
    if store.get_mission(mission_id) is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no mission {mission_id!r}")
    return [EventPublic(**e.model_dump()) for e in store.events(mission_id, after=after)]


@router.get("/{mission_id}/events/stream", summary="A mission's events as server-sent events, until it ends",
            responses={200: {"content": {"text/event-stream": {}}}, **NOT_FOUND})
async def mission_events_stream(mission_id: str, request: Request, store: StoreDep, after: Position = 0):
    if store.get_mission(mission_id) is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no mission {mission_id!r}")

    async def stream():
        last = after
        while not await request.is_disconnected():
            for e in store.events(mission_id, after=last):
                last = e.seq
                yield f"id: {e.seq}\nevent: {e.kind}\ndata: {json.dumps(e.model_dump())}\n\n"
            rec = store.get_mission(mission_id)
            if rec is None or rec.status not in ACTIVE:
                if not store.events(mission_id, after=last):
                    yield f"event: end\ndata: {json.dumps({'status': rec.status if rec else 'gone'})}\n\n"
                    return
            await asyncio.sleep(0.2)

    return StreamingResponse(stream(), media_type="text/event-stream", headers={"Cache-Control": "no-store"})


@router.post("/{mission_id}/abort", response_model=MissionPublic, summary="Abort a queued or running mission",
             responses={**NOT_FOUND, 409: {"model": ErrorPublic, "description": "the mission already ended"}})
async def abort_mission(mission_id: str, service: ServiceDep, body: AbortCreate | None = None):
    try:
        rec = await service.abort(mission_id, (body or AbortCreate()).reason)
    except MissionNotFound as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from None
    except MissionNotActive as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    return _public(rec, service)


@router.get("/{mission_id}/artifacts/{name}",
            summary="An artefact of a mission (PNG plots, report, events, the MCAP flight record)",
            responses={200: {"content": {"image/png": {}, "text/markdown": {}, "application/x-ndjson": {},
                                         "application/json": {}, "application/octet-stream": {}}},
                       404: {"model": ErrorPublic, "description": "no such mission or artefact"}})
async def get_artifact(mission_id: str, name: str, service: ServiceDep):
    if not ARTIFACT_NAME.match(name):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no artefact {name!r}")
    if service.store.get_mission(mission_id) is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no mission {mission_id!r}")
    path = service.artifact_dir(mission_id) / name
    if not path.is_file():
        raise HTTPException(status.HTTP_404_NOT_FOUND,
                            f"mission {mission_id} has no artefact {name!r}; it has {service.artifacts(mission_id)}")
    media = {"png": "image/png", "md": "text/markdown", "jsonl": "application/x-ndjson",
             "json": "application/json", "mcap": "application/octet-stream"}[name.rsplit(".", 1)[1]]
    return FileResponse(path, media_type=media)
