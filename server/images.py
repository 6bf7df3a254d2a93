"""PNG images of the camera views, taken from the tool context.

The ``ToolContext`` (tools/) renders its latest observation; this module only finds that method, encodes and
bounds the result, so the MCP server, the REST routes and the agents share one way to get an image.
"""

from __future__ import annotations

import base64
from collections.abc import Iterable
from typing import Any

VIEWS = ("fpv", "top")


class ImageUnavailable(LookupError):
    """No image of that view (no observation yet, or the context cannot render it)."""


class ImageTooLarge(ValueError):
    pass


def view_png(ctx: Any, view: str, max_bytes: int = 8_000_000) -> bytes:
    """PNG bytes of ``view`` ('fpv' | 'top') of the context's latest observation."""
    if view not in VIEWS:
        raise ImageUnavailable(f"unknown view {view!r}; use one of {VIEWS}")
    data: bytes | None = None
    for attr in ("view_png", "png", "observation_png", "render_png"):
        fn = getattr(ctx, attr, None)
        if callable(fn):
            data = fn(view)
            break
    else:
        fn = getattr(ctx, "view_pngs", None)
        if callable(fn):
            data = fn().get(view)
    if not data:
        raise ImageUnavailable(f"no {view} image available; call observe first")
    if len(data) > max_bytes:
        raise ImageTooLarge(f"{view} image is {len(data)} bytes, above the limit of {max_bytes}")
    return bytes(data)


def view_pngs_b64(ctx: Any, views: Iterable[str], max_bytes: int = 8_000_000) -> dict[str, str]:
    """``{view: base64 PNG}`` for the views that have an image (others are skipped)."""
    out: dict[str, str] = {}
    for v in views:
        try:
            out[v] = base64.b64encode(view_png(ctx, v, max_bytes)).decode()
        except (ImageUnavailable, ImageTooLarge):
            continue
    return out
