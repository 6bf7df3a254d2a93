"""/chat: a conversation; each message runs as a mission and the session keeps the history."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, status

from server.deps import AuthDep, ServiceDep
from server.missions import AgentUnavailable, MissionNotFound
from server.models import REFUSED, ChatCreate, ChatPublic, ErrorPublic

router = APIRouter(prefix="/chat", tags=["chat"], dependencies=[AuthDep])


@router.post("", response_model=ChatPublic, summary="Send a message; waits for the mission it starts",
             responses={404: {"model": ErrorPublic, "description": "no such chat session"}, **REFUSED})
async def chat(body: ChatCreate, service: ServiceDep):
    try:
        return await service.chat(body)
    except MissionNotFound as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from None
    except AgentUnavailable as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from None
