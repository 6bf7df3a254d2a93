"""PNG images of the camera views, taken from the tool context.

The ``ToolContext`` (tools/) renders its latest observation (``view_png``, see ``server.capabilities``); this
module only checks and bounds the result, so the MCP server, the REST routes and the agents share one way to
get an image.
"""

from __future__ import annotations

import base64
from collections.abc import Iterable
from typing import Any

from server.capabilities import RendersViews

VIEWS = ("fpv", "top")


class ImageUnavailable(LookupError):
    """No image of that view (no observation yet, or the context cannot render it)."""


class ImageTooLarge(ValueError):
    pass


def view_png(ctx: Any, view: str, max_bytes: int = 8_000_000) -> bytes:
    """PNG bytes of ``view`` ('fpv' | 'top') of the context's latest observation."""
    if view not in VIEWS:
        raise ImageUnavailable(f"unknown view {view!r}; use one of {VIEWS}")
    data = ctx.view_png(view) if isinstance(ctx, RendersViews) else None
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
