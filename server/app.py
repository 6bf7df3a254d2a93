"""The FastAPI application: REST (missions, chat, observations, health) + MCP over streamable HTTP at ``/mcp``.

``create_app`` only builds the app; every part can be injected (tests pass small tool lists, a fake world, a
mocked Anthropic client). ``agentic-diffusion serve`` runs it under uvicorn.

    agentic-diffusion serve [--host 127.0.0.1] [--port 8000] [--workers 2] [--site F | --scenario NAME] [--seed N]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from mcp.server.streamable_http_manager import StreamableHTTPASGIApp
from mcp.server.transport_security import TransportSecuritySettings
from starlette.routing import Route

from server.auth import BearerGuard, BodyLimit
from server.capabilities import close_context
from server.dashboard import mount_dashboard
from server.fleet import Fleet
from server.mcp_server import _version, build_mcp_server
from server.missions import AgentFactory, MissionService, default_agent_factory
from server.settings import Settings, check_binding, get_settings, is_loopback
from server.store import MissionStore
from server.tool_runtime import ToolRuntime
from server.world import ContextFactory, WorldSpec, build_context, build_contexts, drone_ids, world_spec

log = logging.getLogger(__name__)


def _transport_security(settings: Settings) -> TransportSecuritySettings:
    """DNS-rebinding protection for /mcp: loopback names plus the configured ones. Beyond loopback with no
    configured names the Host check is off; the bearer token (mandatory there) is what keeps strangers out."""
    if not is_loopback(settings.host) and not settings.allowed_hosts:
        return TransportSecuritySettings(enable_dns_rebinding_protection=False)
    hosts = ["127.0.0.1:*", "localhost:*", "[::1]:*", "127.0.0.1", "localhost", *settings.allowed_hosts]
    origins = ["http://127.0.0.1:*", "http://localhost:*", "http://[::1]:*",
               *(f"http://{h}" for h in settings.allowed_hosts), *(f"https://{h}" for h in settings.allowed_hosts)]
    return TransportSecuritySettings(enable_dns_rebinding_protection=True, allowed_hosts=hosts, allowed_origins=origins)


def _default_tools() -> Sequence[Any]:
    from tools.registry import TOOLS

    return TOOLS


def create_app(settings: Settings | None = None, *, tools: Sequence[Any] | None = None, context: Any = None,
               contexts: dict[str, Any] | None = None, context_factory: ContextFactory | None = None,
               agent_factory: AgentFactory | None = None, anthropic_client: Any = None,
               world: WorldSpec | None = None) -> FastAPI:
    """Build the app.

    tools: ToolSpecs to serve (default ``tools.registry.TOOLS``). context: a ready ToolContext (one drone);
    contexts: ready ToolContexts by drone id (a fleet); otherwise they are built at start-up: one drone through
    ``context_factory(world)`` (default: the simulated world of ``server.world``), a fleet (``AD_DRONES`` > 1, or
    a site file listing several drones) through ``server.world.build_contexts``. agent_factory: name -> agent
    (default: offline / Claude from settings; ``anthropic_client`` is handed to the Claude agent, e.g. one whose
    HTTP transport a test mocks).
    """
    settings = settings or get_settings()
    check_binding(settings)
    world = world or world_spec(site=settings.site, scenario=settings.scenario, seed=settings.seed)
    detector = dict(detector_backend=settings.detector_backend, detector_model_dir=settings.detector_model_dir,
                    allow_downloads=settings.allow_downloads, link_certs=settings.link_certs)
    if contexts is not None:
        ids = list(contexts)
    elif context is not None:
        ids = [settings.drone_id]
    else:
        ids = drone_ids(world, settings.drones, settings.drone_id)
    if context_factory is None and context is None and contexts is None and len(ids) == 1:
        def context_factory(spec: WorldSpec) -> Any:
            return build_context(spec, **detector)

    served = list(tools if tools is not None else _default_tools())
    fleet = Fleet([ToolRuntime(served, (contexts or {}).get(d, context), workers=settings.workers, drone_id=d,
                               allow_real_vehicle=settings.fly_real_vehicle) for d in ids])
    mcp_server = build_mcp_server(fleet, max_image_bytes=settings.max_image_bytes)
    # Builds the session manager; we mount its endpoint ourselves so the bearer guard wraps it.
    mcp_server.streamable_http_app(streamable_http_path="/mcp", max_request_body_size=settings.max_body_bytes,
                                   transport_security=_transport_security(settings), host=settings.host)
    session_manager = mcp_server.session_manager
    built_here = context is None and contexts is None

    async def build_world() -> None:
        if fleet.lead.context is not None:
            return
        if len(fleet) == 1 and context_factory is not None:
            fleet.lead.context = await asyncio.to_thread(context_factory, world)
            return
        built = await asyncio.to_thread(build_contexts, world, fleet.ids, **detector)
        for runtime in fleet:
            runtime.context = built[runtime.drone_id]

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        store, n_interrupted = MissionStore.open(settings.db_path)
        if n_interrupted:
            log.warning("%d missions were unfinished when the server last stopped; marked interrupted", n_interrupted)
        await build_world()
        service = MissionService(settings=settings, store=store, fleet=fleet, mcp_server=mcp_server,
                                 agent_factory=agent_factory or default_agent_factory(settings, anthropic_client),
                                 context_factory=context_factory if len(fleet) == 1 else None, world=world)
        app.state.store, app.state.service = store, service
        try:
            async with session_manager.run():
                yield
        finally:
            await service.shutdown()
            fleet.close()
            if built_here:  # we built them, we close them
                for ctx in fleet.contexts().values():
                    await asyncio.to_thread(close_context, ctx)
            store.close()

    app = FastAPI(title="AgenticDiffusion", version=_version(), lifespan=lifespan,
                  description="Language-guided multi-view drone navigation: REST missions and chat, camera "
                              "views, and the agent's tools over MCP (streamable HTTP at /mcp). Send "
                              "'Authorization: Bearer <AD_API_TOKEN>' when the server has a token.")
    app.state.settings = settings
    app.state.fleet = fleet
    app.state.mcp_server = mcp_server

    from server import routes

    routes.install(app)
    app.router.routes.append(Route("/mcp", endpoint=BearerGuard(StreamableHTTPASGIApp(session_manager),
                                                                settings.token())))
    mount_dashboard(app)  # the operator's page at '/' and its live feed
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)
    return app


# ---- agentic-diffusion serve ----------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", help="bind address (default AD_HOST or 127.0.0.1); beyond loopback needs "
                                       "AD_API_TOKEN")
    parser.add_argument("--port", type=int, help="port (default AD_PORT or 8000)")
    parser.add_argument("--workers", type=int, help="threads for heavy tool work (default AD_WORKERS or 2)")
    parser.add_argument("--site", type=lambda p: Path(p).absolute(),
                        help="site file (default AD_SITE; docs/site.md): a real site's cameras, motion capture and "
                             "drone; kind: sim or none = the simulated arena")
    parser.add_argument("--scenario", help="scenario the simulated world starts with (name or file)")
    parser.add_argument("--seed", type=int, help="seed of the simulated world")
    parser.add_argument("--drones", type=int, help="simulated drones in the arena (default AD_DRONES or 1): "
                                                   "drone0 ... droneN-1, each onboard node its own process")
    parser.add_argument("--db", type=lambda p: Path(p).absolute(),
                        help="SQLite file of missions (default AD_DB_PATH, under AD_DATA_DIR)")
    parser.add_argument("--link-certs", help="drone-link certificate folder (`keys init`; default AD_LINK_CERTS): "
                                             "the simulated drone's loopback link runs mutual TLS + access control")
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


def run(args: argparse.Namespace) -> int:
    import uvicorn

    overrides = {k: v for k, v in {"host": args.host, "port": args.port, "workers": args.workers,
                                   "scenario": args.scenario, "seed": args.seed, "db_path": args.db, "site": args.site,
                                   "drones": args.drones,
                                   "link_certs": args.link_certs}.items()
                 if v is not None}
    settings = Settings(**overrides) if overrides else get_settings()
    try:
        app = create_app(settings)
    except ValueError as exc:
        print(f"error: {exc}")
        return 2
    logging.basicConfig(level=args.log_level.upper())
    print(f"serving on http://{settings.host}:{settings.port}  (REST, docs at /docs, MCP at /mcp)")
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level,
                limit_concurrency=256, timeout_graceful_shutdown=10)
    return 0
