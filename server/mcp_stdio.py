"""``agentic-diffusion mcp``: the MCP tools over stdio, for desktop clients (Claude Desktop, Claude Code, OpenClaw).

stdout carries the protocol, so everything else (logs, progress bars) goes to stderr. The world is the simulated
arena by default (``--scenario``, ``--seed``), a real site's with ``--site F`` (or AD_SITE); flying a real vehicle
stays off unless ``AD_FLY_REAL_VEHICLE``.
"""

from __future__ import annotations

import argparse
import logging
import sys

import anyio


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--site", help="site file (default AD_SITE; docs/site.md); none = the simulated arena")
    parser.add_argument("--scenario", help="scenario the simulated world starts with (name or file)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the simulated world")
    parser.add_argument("--workers", type=int, default=None, help="threads for heavy tool work")
    parser.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr)
    from server.capabilities import close_context
    from server.mcp_server import build_mcp_server
    from server.settings import get_settings
    from server.tool_runtime import ToolRuntime
    from server.world import build_context, world_spec
    from tools.registry import TOOLS

    settings = get_settings()
    spec = world_spec(site=args.site or settings.site, scenario=args.scenario or settings.scenario,
                      seed=args.seed if args.seed is not None else settings.seed)
    ctx = build_context(spec, detector_backend=settings.detector_backend,
                        detector_model_dir=settings.detector_model_dir, allow_downloads=settings.allow_downloads)
    runtime = ToolRuntime(TOOLS, ctx, workers=args.workers or settings.workers, drone_id=settings.drone_id,
                          allow_real_vehicle=settings.fly_real_vehicle)
    server = build_mcp_server(runtime, max_image_bytes=settings.max_image_bytes)
    try:
        anyio.run(server.run_stdio_async)
    except KeyboardInterrupt:
        pass
    finally:
        runtime.close()
        close_context(ctx)
    return 0
