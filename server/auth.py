"""Bearer-token authentication for REST and ``/mcp``, and a request-body size limit.

One static token (``AD_API_TOKEN``), compared in constant time (``hmac.compare_digest``). Without a token the
server accepts every request, which is only allowed on loopback (``server.settings.check_binding``).
"""

from __future__ import annotations

import hmac
import json

from starlette.types import ASGIApp, Receive, Scope, Send


def token_matches(authorization: str | None, expected: str | None) -> bool:
    """Whether an ``Authorization`` header carries the expected bearer token (always True without a token)."""
    if not expected:
        return True
    if not authorization:
        return False
    scheme, _, value = authorization.partition(" ")
    if scheme.lower() != "bearer" or not value:
        return False
    return hmac.compare_digest(value.strip().encode(), expected.encode())


def _header(scope: Scope, name: bytes) -> str | None:
    for k, v in scope.get("headers", []):
        if k.lower() == name:
            return v.decode("latin-1")
    return None


async def _json_response(send: Send, status: int, body: dict, headers: list[tuple[bytes, bytes]] = ()) -> None:
    data = json.dumps(body).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(data)).encode()),
                            *headers]})
    await send({"type": "http.response.body", "body": data})


class BearerGuard:
    """ASGI wrapper that answers 401 unless the request carries the token (used around the MCP endpoint)."""

    def __init__(self, app: ASGIApp, token: str | None) -> None:
        self.app = app
        self.token = token

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and not token_matches(_header(scope, b"authorization"), self.token):
            await _json_response(send, 401, {"detail": "missing or wrong bearer token; send "
                                                       "'Authorization: Bearer <AD_API_TOKEN>'"},
                                 [(b"www-authenticate", b'Bearer realm="agentic-diffusion"')])
            return
        await self.app(scope, receive, send)


class BodyTooLarge(Exception):
    pass


class BodyLimit:
    """Refuse bodies above ``max_bytes`` with 413: by Content-Length up front, else while streaming."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = _header(scope, b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            await _json_response(send, 413, {"detail": f"request body of {length} bytes is above the limit of "
                                                       f"{self.max_bytes} bytes"})
            return
        seen = 0
        started = False

        async def limited_receive():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise BodyTooLarge()
            return message

        async def tracking_send(message):
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except BodyTooLarge:
            if not started:
                await _json_response(send, 413, {"detail": f"request body is above the limit of {self.max_bytes} "
                                                           "bytes"})
