"""The operator's dashboard: a static page at ``/`` and a live feed of the drone and its missions.

``mount_dashboard(app)`` adds, to an app built by ``server.app.create_app``:

- ``GET /``              the page (``server/static/index.html``; no token needed: it holds no data);
- ``GET /static/...``    its JS and CSS;
- ``GET /dashboard/cameras``  ``{"views": {view: {width, height, P, position}}, "arena": {xmin, xmax, ymin, ymax}}``:
  the calibration of both views as 3x4 projection matrices (world [m] -> pixel) and the flyable box, so the
  page can draw planned and flown paths over the top view; token required;
- ``GET /dashboard/frame/{view}.png``  the latest observation's view with its id (``X-Observation-Id``), so the
  page draws detections only on the picture they were found in; token required;
- ``GET /events/stream`` server-sent events, token required (``Authorization: Bearer``): the drone's state
  (``state``, ~5 Hz), watchdog mode changes and onboard link events (``watchdog``), mission status changes
  (``mission``) and every stored mission event (``mission_event``: tool calls, results, progress, ...).
  The first event, ``hello``, is a snapshot: server facts, the latest state, recent missions, the flown track
  of the running mission so far; and ``link_security`` whenever the link's rejection counts change (refused TLS
  handshakes, wrong-role sessions, rejected messages, on the node and on the ground; see docs/link.md).

Everything is read through what the server already has: ``app.state.runtime`` (the tool context's
``drone_state()`` / ``camera(view)``, the link client's ``subscribe_events`` where it exists) and
``app.state.store`` (missions and their events). One ``LiveHub`` per app polls these once and fans out to
every open stream; it runs only while somebody watches.

Auth: the browser's ``EventSource`` cannot send headers, so the page reads the stream with ``fetch`` and a
``ReadableStream`` (see static/app.js); no token ever travels in a URL the server logs.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from fastapi import APIRouter, FastAPI, HTTPException, Request, status
from fastapi.responses import FileResponse, Response, StreamingResponse
from fastapi.staticfiles import StaticFiles
from starlette.routing import Mount

from server.capabilities import (
    CalibratedCameras,
    FlyableBox,
    HasArena,
    HasDrone,
    LinkEventSource,
    ObservesWithIds,
    ReportsDroneState,
)
from server.deps import AuthDep
from server.images import ImageTooLarge, ImageUnavailable, view_png

if TYPE_CHECKING:
    from drone_link.drone import LinkEvent
    from server.missions import MissionService
    from server.store import MissionStore
    from server.tool_runtime import ToolRuntime

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().parent / "static"
STATIC_MOUNT = "dashboard-static"  # the name of the /static mount; its presence means the dashboard is mounted
POLL_S = 0.2  # the drone state (5 Hz on the stream: the page only needs to look smooth) and the store's new events
KEEPALIVE_S = 15.0  # an SSE comment this often keeps proxies from closing an idle stream
TRACK_MAX_POINTS = 5000  # flown track kept per running mission (5 Hz: over 15 minutes of flight)
RECENT_MISSIONS = 10
LINK_SECURITY_POLL_S = 2.0  # the node's rejection counters (one query to the node each time)
QUEUE_MAX = 1000  # per subscriber; a page that stops reading loses its stream rather than the server's memory


def _sse(kind: str, data: Any, event_id: int | None = None) -> str:
    head = f"id: {event_id}\n" if event_id is not None else ""
    return f"{head}event: {kind}\ndata: {json.dumps(data, default=str, separators=(',', ':'))}\n\n"


def _summary(rec: Any) -> dict[str, Any]:
    return {"id": rec.id, "status": rec.status, "instruction": rec.instruction, "agent": rec.agent,
            "drone_id": rec.drone_id, "created_at": rec.created_at, "updated_at": rec.updated_at,
            "error": rec.error}


def _camera_matrix(cam: Any) -> dict[str, Any]:
    """A ``world.camera.PinholeCamera``-like object -> {width, height, P}: [col*w, row*w, w]^T = P @ [x, y, z, 1]^T."""
    import numpy as np

    K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
    R_cw = np.asarray(cam.R_wc, float).T  # world -> camera
    t = -R_cw @ np.asarray(cam.t_wc, float)
    P = K @ np.hstack([R_cw, t[:, None]])
    return {"width": int(cam.width), "height": int(cam.height), "P": P.round(9).tolist(),
            "position": [float(v) for v in cam.t_wc]}


def _frame(ctx: Any, view: str, max_bytes: int) -> tuple[str | None, bytes]:
    """(observation id, PNG) of ``view`` of the context's latest observation, taken together.

    The id tells the page which detections belong on the picture: the FPV moves with the drone, so boxes found
    in one observation are wrong on the next. ``ToolContext.observe(refresh=False)`` hands out id and images
    under one lock (it never takes a new observation, so a running mission is not disturbed); a context
    without it gets the plain PNG and no id.
    """
    import cv2
    import numpy as np

    if isinstance(ctx, ObservesWithIds):
        try:
            obs_id, obs = ctx.observe(refresh=False)
            rgb = obs.top_rgb if view == "top" else obs.fpv_rgb
        except (AttributeError, TypeError, ValueError):
            pass
        else:
            ok, buf = cv2.imencode(".png", np.ascontiguousarray(np.asarray(rgb)[..., ::-1]))
            if not ok:
                raise ImageUnavailable(f"could not encode the {view} image")
            if len(buf) > max_bytes:
                raise ImageTooLarge(f"{view} image is {len(buf)} bytes, above the limit of {max_bytes}")
            return str(obs_id), buf.tobytes()
    return None, view_png(ctx, view, max_bytes)


class LiveHub:
    """Polls the drone and the mission store once for all open streams and fans the news out."""

    def __init__(self, app: FastAPI) -> None:
        self.app = app
        self.subscribers: set[asyncio.Queue] = set()
        self.state: dict[str, Any] | None = None
        self.mode: str | None = None
        self.missions: dict[str, dict[str, Any]] = {}  # id -> summary of the recent missions
        self.last_seq: dict[str, int] = {}
        self.track: deque[list[float]] = deque(maxlen=TRACK_MAX_POINTS)
        self.track_mission: str | None = None
        self._task: asyncio.Task | None = None
        self._link_ctx: Any = None
        self._unsubscribe_link: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.link_security: dict[str, Any] | None = None
        self._security_due = 0.0

    # ---- subscribers ----------------------------------------------------------------------------------
    def subscribe(self) -> asyncio.Queue:
        q: asyncio.Queue = asyncio.Queue(maxsize=QUEUE_MAX)
        self.subscribers.add(q)
        if self._task is None or self._task.done():
            self._loop = asyncio.get_running_loop()
            self._task = asyncio.create_task(self._run(), name="dashboard-live-hub")
        return q

    def unsubscribe(self, q: asyncio.Queue) -> None:
        self.subscribers.discard(q)
        if not self.subscribers and self._task is not None:
            self._task.cancel()  # nobody watches: stop polling
            self._task = None
            self._drop_link()

    def publish(self, kind: str, data: Any) -> None:
        for q in list(self.subscribers):
            try:
                q.put_nowait((kind, data))
            except asyncio.QueueFull:  # a stalled page: end its stream; it reconnects and gets a fresh hello
                while not q.empty():
                    q.get_nowait()
                q.put_nowait(("_closed", None))
                self.subscribers.discard(q)

    # What create_app puts on app.state: runtime at build time, store and service at start-up (before any
    # request, so before any stream starts this hub).
    @property
    def runtime(self) -> ToolRuntime:
        return self.app.state.runtime

    @property
    def service(self) -> MissionService:
        return self.app.state.service

    @property
    def store(self) -> MissionStore:
        return self.app.state.store

    def snapshot(self) -> dict[str, Any]:
        return {"drone_id": self.runtime.drone_id,
                "world": self.service.world.model_dump(),
                "state": self.state, "mode": self.mode,
                "missions": sorted(self.missions.values(), key=lambda m: m["created_at"], reverse=True),
                "track": {"mission_id": self.track_mission, "points": list(self.track)},
                "link_security": self.link_security,
                "server_time": time.time()}

    # ---- polling --------------------------------------------------------------------------------------
    async def _run(self) -> None:
        first = True
        while True:
            try:
                await asyncio.to_thread(self._poll_missions, first)
                first = False
                await self._poll_state()
                await self._poll_link_security()
            except asyncio.CancelledError:
                raise
            except Exception:  # a hiccup (world being swapped, store busy) must not end everyone's stream
                log.exception("dashboard live poll failed")
            await asyncio.sleep(POLL_S)

    async def _poll_state(self) -> None:
        ctx = self.runtime.context
        if not isinstance(ctx, ReportsDroneState):
            return
        self._ensure_link(ctx)
        s = await asyncio.to_thread(ctx.drone_state)
        data = s.model_dump(mode="json")
        data["executing"] = bool(self.runtime.executing)
        self.state = data
        self.publish("state", data)
        running = next((m["id"] for m in self.missions.values() if m["status"] == "running"), None)
        if running is not None:
            if running != self.track_mission:
                self.track_mission, self.track = running, deque(maxlen=TRACK_MAX_POINTS)
            p = [round(float(v), 4) for v in data["position"]]
            if not self.track or max(abs(a - b) for a, b in zip(p, self.track[-1])) > 1e-3:
                self.track.append(p)
        mode = str(data.get("mode"))
        if mode != self.mode:
            if self._unsubscribe_link is None:  # the link reports its own transitions, with their causes
                self.publish("watchdog", {"kind": "mode", "from": self.mode, "to": mode, "t": data.get("t"),
                                          "link_ok": data.get("link_ok"), "text": ""})
            self.mode = mode

    async def _poll_link_security(self) -> None:
        if time.monotonic() < self._security_due:
            return
        self._security_due = time.monotonic() + LINK_SECURITY_POLL_S
        ctx = getattr(getattr(self.app.state, "runtime", None), "context", None)
        get = getattr(getattr(ctx, "drone", None), "security_summary", None)
        if not callable(get):
            return
        summary = await asyncio.to_thread(get)
        if summary != self.link_security:
            self.link_security = summary
            self.publish("link_security", summary)

    def _poll_missions(self, first: bool) -> None:
        store = self.store
        for rec in store.list_missions(limit=RECENT_MISSIONS):
            old = self.missions.get(rec.id)
            summary = _summary(rec)
            if old is None or old["status"] != rec.status or old["updated_at"] != rec.updated_at:
                self.missions[rec.id] = summary
                if not first:
                    self.publish("mission", summary)
            # Every recent mission, not only active ones: 'finished' is written just after the final status.
            evs = store.events(rec.id, after=self.last_seq.get(rec.id, 0))
            if evs:
                self.last_seq[rec.id] = evs[-1].seq
            if first:  # a page reads earlier events over REST; the stream carries what comes after
                continue
            for e in evs:
                self.publish("mission_event", {"mission_id": rec.id, **e.model_dump()})
        if len(self.missions) > 4 * RECENT_MISSIONS:  # forget old ones
            for mid in sorted(self.missions, key=lambda k: self.missions[k]["created_at"])[:-RECENT_MISSIONS]:
                self.missions.pop(mid, None)
                self.last_seq.pop(mid, None)

    # ---- onboard link events (watchdog transitions, failsafe) ------------------------------------------
    def _ensure_link(self, ctx: Any) -> None:
        if ctx is self._link_ctx:
            return
        self._drop_link()
        self._link_ctx = ctx
        drone = ctx.drone if isinstance(ctx, HasDrone) else None
        if not isinstance(drone, LinkEventSource):
            return
        loop = self._loop

        def on_event(ev: LinkEvent) -> None:  # called on a zenoh thread
            data = ev.as_dict()
            if loop is not None and not loop.is_closed():
                loop.call_soon_threadsafe(self.publish, "watchdog", data)

        try:
            self._unsubscribe_link = drone.subscribe_events(on_event)
        except Exception:
            log.exception("could not subscribe to the drone link's events")

    def _drop_link(self) -> None:
        if callable(self._unsubscribe_link):
            with contextlib.suppress(Exception):
                self._unsubscribe_link()
        self._unsubscribe_link = None
        self._link_ctx = None


def _calibration(ctx: CalibratedCameras) -> dict[str, Any]:
    """Both views' projection matrices (a view without an observation yet is left out) and the arena."""
    views = {}
    for view in ("top", "fpv"):
        with contextlib.suppress(Exception):
            views[view] = _camera_matrix(ctx.camera(view))
    a = ctx.arena if isinstance(ctx, HasArena) else None
    arena = ({"xmin": float(a.xmin), "xmax": float(a.xmax), "ymin": float(a.ymin), "ymax": float(a.ymax)}
             if isinstance(a, FlyableBox) else None)
    return {"views": views, "arena": arena}


async def _event_stream(hub: LiveHub, request: Request):
    """The SSE body of one page: the hello snapshot, then the hub's news until the page goes away."""
    q = hub.subscribe()
    try:
        for _ in range(40):  # the first watcher: give the hub up to 2 s for a state for the snapshot
            if hub.state is not None:
                break
            await asyncio.sleep(0.05)
        yield _sse("hello", hub.snapshot())
        last_sent = time.monotonic()
        while not await request.is_disconnected():
            try:
                kind, data = await asyncio.wait_for(q.get(), 1.0)
            except asyncio.TimeoutError:
                if time.monotonic() - last_sent > KEEPALIVE_S:
                    yield ": keepalive\n\n"
                    last_sent = time.monotonic()
                continue
            if kind == "_closed":
                return
            yield _sse(kind, data)
            last_sent = time.monotonic()
    finally:
        hub.unsubscribe(q)


def _router(hub: LiveHub) -> APIRouter:
    router = APIRouter(tags=["dashboard"])

    @router.get("/", include_in_schema=False)
    async def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html",
                            headers={"Cache-Control": "no-cache"})

    @router.get("/dashboard/cameras", dependencies=[AuthDep],
                summary="Calibration of both views as 3x4 projection matrices, world [m] -> [col, row] [px], "
                        "and the arena's bounds [m]")
    async def cameras(request: Request) -> dict[str, Any]:
        ctx = request.app.state.runtime.context
        if not isinstance(ctx, CalibratedCameras):
            raise HTTPException(status.HTTP_404_NOT_FOUND, "this drone's context has no camera calibration")
        return await asyncio.to_thread(_calibration, ctx)

    @router.get("/dashboard/frame/{view}.png", dependencies=[AuthDep],
                summary="PNG of a view of the latest observation, with its id in the X-Observation-Id header",
                responses={200: {"content": {"image/png": {}}}})
    async def frame(view: Literal["fpv", "top"], request: Request) -> Response:
        ctx = request.app.state.runtime.context
        if ctx is None:
            raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the world is still starting; retry in a moment")
        try:
            obs_id, png = await asyncio.to_thread(_frame, ctx, view, request.app.state.settings.max_image_bytes)
        except ImageUnavailable as exc:
            raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from None
        except ImageTooLarge as exc:
            raise HTTPException(status.HTTP_507_INSUFFICIENT_STORAGE, str(exc)) from None
        headers = {"Cache-Control": "no-store"}
        if obs_id is not None:
            headers["X-Observation-Id"] = obs_id
        return Response(png, media_type="image/png", headers=headers)

    @router.get("/events/stream", dependencies=[AuthDep],
                summary="Live drone state, watchdog mode and mission events as server-sent events",
                responses={200: {"content": {"text/event-stream": {}}}})
    async def events_stream(request: Request) -> StreamingResponse:
        return StreamingResponse(_event_stream(hub, request), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})

    return router


def _is_mounted(app: FastAPI) -> bool:
    return any(isinstance(r, Mount) and r.name == STATIC_MOUNT for r in app.router.routes)


def mount_dashboard(app: FastAPI) -> None:
    """Serve the dashboard on ``app``: the page at ``/``, files at ``/static``, the live feed at
    ``/events/stream`` and camera calibration at ``/dashboard/cameras``. Call once, in the app factory (a
    second call does nothing)."""
    if _is_mounted(app):
        return
    hub = app.state.dashboard_hub = LiveHub(app)  # one per app, however many pages watch
    router = _router(hub)
    # Before any catch-all mount at '/' (settings.dashboard_dir), so our routes are matched first.
    routes = app.router.routes
    n_before = len(routes)
    app.include_router(router)
    app.mount("/static", StaticFiles(directory=str(STATIC_DIR)), name=STATIC_MOUNT)
    added = routes[n_before:]
    del routes[n_before:]
    first_catch_all = next((i for i, r in enumerate(routes) if isinstance(r, Mount) and r.path == ""), len(routes))
    routes[first_catch_all:first_catch_all] = added
