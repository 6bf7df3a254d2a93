"""One router per resource: missions, chat, observations, health; and how their refusals render."""

from __future__ import annotations

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from world.validation import describe_errors


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    # FastAPI's own renderer echoes each rejected value: NaN or a lone surrogate then fails to render (a 500),
    # and a secret or a file's content would come back verbatim. Field and reason only.
    return JSONResponse({"detail": describe_errors(exc.errors())}, status_code=status.HTTP_422_UNPROCESSABLE_CONTENT)


def install(app: FastAPI) -> None:
    """Mount every resource's router and the 422 renderer."""
    from server.routes import chat, drone, drones, health, missions, observations

    for module in (health, missions, chat, observations, drone, drones):
        app.include_router(module.router)
    app.add_exception_handler(RequestValidationError, _validation_error)
