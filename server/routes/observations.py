"""/observations/{fpv|top}.png: the latest camera images."""

from __future__ import annotations

import asyncio
from typing import Literal

from fastapi import APIRouter, HTTPException, status
from fastapi.responses import Response

from server.deps import AuthDep, RuntimeDep, SettingsDep
from server.images import ImageTooLarge, ImageUnavailable, view_png
from server.models import ErrorPublic
from tools.errors import ToolError

router = APIRouter(prefix="/observations", tags=["observations"], dependencies=[AuthDep])


@router.get("/{view}.png", summary="PNG of a camera view of the latest observation",
            responses={200: {"content": {"image/png": {}}},
                       404: {"model": ErrorPublic, "description": "no image of that view yet"},
                       503: {"model": ErrorPublic, "description": "the world or its cameras are not ready"},
                       507: {"model": ErrorPublic, "description": "the image is larger than AD_MAX_IMAGE_BYTES"}})
async def observation_png(view: Literal["fpv", "top"], runtime: RuntimeDep, settings: SettingsDep,
                          refresh: bool = False):
    ctx = runtime.context
    if ctx is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the world is still starting; retry in a moment")

    def grab() -> bytes:
        if refresh and callable(getattr(ctx, "observe", None)):
            ctx.observe(refresh=True)
        return view_png(ctx, view, settings.max_image_bytes)

    try:
        png = await asyncio.to_thread(grab)
    except ImageUnavailable as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from None
    except ToolError as exc:  # e.g. the cameras are not reachable
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc)) from None
    except ImageTooLarge as exc:
        raise HTTPException(status.HTTP_507_INSUFFICIENT_STORAGE, str(exc)) from None
    return Response(png, media_type="image/png", headers={"Cache-Control": "no-store"})
