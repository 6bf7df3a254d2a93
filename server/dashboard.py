"""The operator's dashboard: a static page at ``/`` and a live feed of the fleet and its missions.

``mount_dashboard(app)`` adds, to an app built by ``server.app.create_app``:

- ``GET /``              the page (``server/static/index.html``; no token needed: it holds no data);
- ``GET /static/...``    its JS and CSS;
- ``GET /dashboard/cameras[?drone=ID]``  ``{"views": {view: {width, height, P, position}}, "arena": {xmin, xmax,
  ymin, ymax}}``: the calibration of both views as 3x4 projection matrices (world [m] -> pixel) and the flyable
  box, so the page can draw planned and flown paths over the top view; token required;
- ``GET /dashboard/frame/{view}.png[?drone=ID]``  the latest observation's view with its id
  (``X-Observation-Id``), so the page draws detections only on the picture they were found in; token required.
  Without ``drone``: the first drone's (the page's top view; one FPV per drone, by its id);
- ``GET /events/stream`` server-sent events, token required (``Authorization: Bearer``): each drone's state
  (``state``, ~5 Hz, with its ``drone_id`` and ``executing``), each drone's facts when they change (``drone``:
  online, executing, current leg, its reservation in the fleet's sky and whom it waits for, its mission queue,
  as ``GET /drones`` gives them), watchdog mode changes and onboard link events (``watchdog``), mission status
  changes (``mission``) and every stored mission event (``mission_event``: tool calls, results, progress, ...).
  The first event, ``hello``, is a snapshot: server facts, recent missions, every drone (``drones``: its facts,
  latest state and mode, link security and the flown track of its running mission so far) and, as a one-drone
  page reads them, the first drone's ``drone_id``, ``state``, ``mode``, ``track`` and ``link_security``; then
  ``link_security`` whenever a link's rejection counts change (refused TLS handshakes, wrong-role sessions,
  rejected messages, on the node and on the ground; see docs/link.md). On a fleet, ``watchdog`` and
  ``link_security`` events carry the ``drone_id`` they are about; a one-drone server's are as they always were.

Everything is read through what the server already has: ``app.state.fleet`` (each drone's tool context:
``drone_state()`` / ``camera(view)``, the link client's ``subscribe_events`` and ``security_summary`` where they
exist, the fleet's shared sky), ``app.state.service`` (each drone's queue) and ``app.state.store`` (missions and
their events). One ``LiveHub`` per app polls these once per tick for every open stream (each drone in its own
worker thread, so a slow link holds up nobody else and never the event loop) and fans out to every page; it runs
only while somebody watches.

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
from typing import TYPE_CHECKING, Annotated, Any, Literal

from fastapi import APIRouter, FastAPI, HTTPException, Query, Request, status
from fastapi.responses import FileResponse, Response, StreamingResponse
from fastapi.staticfiles import StaticFiles
from starlette.routing import Mount

from server.capabilities import (
    CalibratedCameras,
    FlyableBox,
    HasArena,
    HasDrone,
    InFleetSky,
    LinkEventSource,
    ObservesWithIds,
    ReportsDroneState,
)
from server.deps import AuthDep
from server.fleet import drone_facts
from server.images import ImageTooLarge, ImageUnavailable, view_png

if TYPE_CHECKING:
    from drone_link.drone import LinkEvent
    from server.fleet import Fleet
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
    """Polls the fleet and the mission store once for all open streams and fans the news out."""

    def __init__(self, app: FastAPI) -> None:
        self.app = app
        self.subscribers: set[asyncio.Queue] = set()
        self.state: dict[str, Any] | None = None  # the lead drone's latest state (what a one-drone page shows)
        self.mode: str | None = None  # the lead drone's mode
        self.states: dict[str, dict[str, Any]] = {}  # drone id -> its latest state
        self.modes: dict[str, str] = {}  # drone id -> its latest mode
        self.drones: dict[str, dict[str, Any]] = {}  # drone id -> {id, online, executing, leg, sky, queue, mission}
        self.queues: dict[str, list[str]] = {}  # drone id -> its active missions, running first
        self.missions: dict[str, dict[str, Any]] = {}  # id -> summary of the recent missions
        self.last_seq: dict[str, int] = {}
        self.tracks: dict[str, tuple[str, deque[list[float]]]] = {}  # drone id -> (mission id, its flown track)
        self._task: asyncio.Task | None = None
        self._links: dict[str, tuple[Any, Any]] = {}  # drone id -> (context subscribed to, unsubscribe or None)
        self._loop: asyncio.AbstractEventLoop | None = None
        self.link_security: dict[str, Any] | None = None  # the lead drone's
        self.link_securities: dict[str, dict[str, Any] | None] = {}  # drone id -> its link's rejection counts
        self._security_due = 0.0
        self._failing: set[str] = set()  # drones whose last read failed (logged once, not at 5 Hz)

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
            self._drop_links()

    def publish(self, kind: str, data: Any) -> None:
        for q in list(self.subscribers):
            try:
                q.put_nowait((kind, data))
            except asyncio.QueueFull:  # a stalled page: end its stream; it reconnects and gets a fresh hello
                while not q.empty():
                    q.get_nowait()
                q.put_nowait(("_closed", None))
                self.subscribers.discard(q)

    # What create_app puts on app.state: the fleet at build time, store and service at start-up (before any
    # request, so before any stream starts this hub).
    @property
    def fleet(self) -> Fleet:
        return self.app.state.fleet

    @property
    def runtime(self) -> ToolRuntime:
        """The lead drone's runtime: what the one-drone parts of the feed (``state``, ``track``) describe."""
        return self.fleet.lead

    @property
    def service(self) -> MissionService:
        return self.app.state.service

    @property
    def store(self) -> MissionStore:
        return self.app.state.store

    def _tagged(self, drone_id: str, data: dict[str, Any]) -> dict[str, Any]:
        """``data`` with the drone it is about, on a fleet; a one-drone server's events stay as they were."""
        return {**data, "drone_id": drone_id} if len(self.fleet) > 1 else data

    def snapshot(self) -> dict[str, Any]:
        lead = self.runtime.drone_id
        lead_track = self.tracks.get(lead)
        drones = []
        for d in self.fleet.ids:
            mission_id, points = self.tracks.get(d, (None, ()))
            drones.append({**self.drones.get(d, _no_summary(d)), "state": self.states.get(d),
                           "mode": self.modes.get(d), "link_security": self.link_securities.get(d),
                           "track": {"mission_id": mission_id, "points": list(points)}})
        return {"drone_id": lead,
                "world": self.service.world.model_dump(),
                "state": self.state, "mode": self.mode,
                "missions": sorted(self.missions.values(), key=lambda m: m["created_at"], reverse=True),
                "track": {"mission_id": lead_track[0] if lead_track else None,
                          "points": list(lead_track[1]) if lead_track else []},
                "link_security": self.link_security,
                "drones": drones,
                "server_time": time.time()}

    # ---- polling --------------------------------------------------------------------------------------
    async def _run(self) -> None:
        first = True
        while True:
            try:
                await self._poll_missions(first)
                first = False
                await self._poll_drones()
                await self._poll_link_security()
            except asyncio.CancelledError:
                raise
            except Exception:  # a hiccup (world being swapped, store busy) must not end everyone's stream
                log.exception("dashboard live poll failed")
            await asyncio.sleep(POLL_S)

    async def _poll_drones(self) -> None:
        """Every drone's state at once (one worker thread each, so a slow link delays nobody else and the tick
        takes as long as the slowest drone, not the sum), the fleet's sky, then the news on the stream."""
        runtimes = list(self.fleet)
        for runtime in runtimes:
            self._ensure_link(runtime.drone_id, runtime.context)
        *reads, skies = await asyncio.gather(*(asyncio.to_thread(_read_drone, r) for r in runtimes),
                                             asyncio.to_thread(_read_skies, runtimes), return_exceptions=True)
        if isinstance(skies, BaseException):
            if " sky" not in self._failing:
                log.warning("dashboard: could not read the fleet's sky: %r", skies)
                self._failing.add(" sky")
            skies = {}
        else:
            self._failing.discard(" sky")
        for runtime, read in zip(runtimes, reads):
            d = runtime.drone_id
            if isinstance(read, BaseException):
                if d not in self._failing:
                    log.warning("dashboard: could not read %s's state: %r", d, read)
                    self._failing.add(d)
                read = None
            else:
                self._failing.discard(d)
            state, online = read if read is not None else (None, False)
            self._summarise(runtime, online, skies.get(d))
            if state is not None:
                self._on_state(runtime, state)

    def _summarise(self, runtime: ToolRuntime, online: bool, sky: dict[str, Any] | None) -> None:
        """A drone's facts as ``GET /drones`` gives them (less its state, which has its own event); published
        as ``drone`` when they change."""
        d = runtime.drone_id
        summary = drone_facts(d, online=online, executing=bool(runtime.executing), sky=sky,
                              queue=list(self.queues.get(d, [])), running=self._running(d))
        if summary != self.drones.get(d):
            self.drones[d] = summary
            self.publish("drone", summary)

    def _on_state(self, runtime: ToolRuntime, state: dict[str, Any]) -> None:
        d = runtime.drone_id
        state["executing"] = bool(runtime.executing)
        state["drone_id"] = d
        self.states[d] = state
        if runtime is self.runtime:
            self.state = state
        self.publish("state", state)
        running = self._running(d)
        if running is not None:
            mission_id, track = self.tracks.get(d, (None, None))
            if running != mission_id or track is None:
                track = deque(maxlen=TRACK_MAX_POINTS)
                self.tracks[d] = (running, track)
            p = [round(float(v), 4) for v in state["position"]]
            if not track or max(abs(a - b) for a, b in zip(p, track[-1])) > 1e-3:
                track.append(p)
        mode = str(state.get("mode"))
        if mode != self.modes.get(d):
            if self._links.get(d, (None, None))[1] is None:  # the link reports its own transitions, with causes
                self.publish("watchdog", self._tagged(d, {"kind": "mode", "from": self.modes.get(d), "to": mode,
                                                          "t": state.get("t"), "link_ok": state.get("link_ok"),
                                                          "text": ""}))
            self.modes[d] = mode
            if runtime is self.runtime:
                self.mode = mode

    def _running(self, drone_id: str) -> str | None:
        """The mission flying ``drone_id`` now: the head of its queue, once it runs."""
        queue = self.queues.get(drone_id)
        if queue is None:  # no queues from the service: a recent running mission that names this drone
            queue = [m["id"] for m in self.missions.values() if drone_id in str(m["drone_id"]).split(",")
                     and m["status"] == "running"]
        head = self.missions.get(queue[0]) if queue else None
        return head["id"] if head is not None and head["status"] == "running" else None

    async def _poll_link_security(self) -> None:
        if time.monotonic() < self._security_due:
            return
        self._security_due = time.monotonic() + LINK_SECURITY_POLL_S
        asked = [(r.drone_id, get) for r in self.fleet
                 if callable(get := getattr(getattr(r.context, "drone", None), "security_summary", None))]
        if not asked:
            return
        got = await asyncio.gather(*(asyncio.to_thread(get) for _, get in asked), return_exceptions=True)
        lead = self.runtime.drone_id
        for (d, _), summary in zip(asked, got):
            if isinstance(summary, BaseException):
                log.warning("could not read %s's link security: %r", d, summary)
                continue
            if summary != self.link_securities.get(d):
                self.link_securities[d] = summary
                if d == lead:
                    self.link_security = summary
                self.publish("link_security", self._tagged(d, summary) if isinstance(summary, dict) else summary)

    async def _poll_missions(self, first: bool) -> None:
        news, missions, last_seq, queues = await asyncio.to_thread(self._read_store, first)
        # Applied here, on the event loop, like everything else the hub keeps: a hello snapshot taken meanwhile
        # never sees the dicts change under it, and the queues are only ever fed from the loop.
        self.missions.update(missions)
        self.last_seq.update(last_seq)
        if queues is not None:
            self.queues = queues
        if len(self.missions) > 4 * RECENT_MISSIONS:  # forget old ones
            for mid in sorted(self.missions, key=lambda k: self.missions[k]["created_at"])[:-RECENT_MISSIONS]:
                self.missions.pop(mid, None)
                self.last_seq.pop(mid, None)
        for kind, data in news:
            self.publish(kind, data)

    def _read_store(self, first: bool) -> tuple[list[tuple[str, Any]], dict[str, Any], dict[str, int],
                                                 dict[str, list[str]] | None]:
        """(news to publish, changed mission summaries, last event seqs, every drone's queue), read in a worker
        thread; it only reads what the hub keeps."""
        store = self.store
        news: list[tuple[str, Any]] = []
        missions: dict[str, Any] = {}
        last_seq: dict[str, int] = {}
        for rec in store.list_missions(limit=RECENT_MISSIONS):
            old = self.missions.get(rec.id)
            summary = _summary(rec)
            if old is None or old["status"] != rec.status or old["updated_at"] != rec.updated_at:
                missions[rec.id] = summary
                if not first:
                    news.append(("mission", summary))
            # Every recent mission, not only active ones: 'finished' is written just after the final status.
            evs = store.events(rec.id, after=self.last_seq.get(rec.id, 0))
            if evs:
                last_seq[rec.id] = evs[-1].seq
            if first:  # a page reads earlier events over REST; the stream carries what comes after
                continue
            news.extend(("mission_event", {"mission_id": rec.id, **e.model_dump()}) for e in evs)
        get_queues = getattr(self.service, "queues", None)  # every drone's queue: one look for the whole fleet
        return news, missions, last_seq, get_queues() if callable(get_queues) else None

    # ---- onboard link events (watchdog transitions, failsafe) ------------------------------------------
    def _ensure_link(self, drone_id: str, ctx: Any) -> None:
        if drone_id in self._links and self._links[drone_id][0] is ctx:
            return
        self._drop_link(drone_id)
        self._links[drone_id] = (ctx, None)
        drone = ctx.drone if isinstance(ctx, HasDrone) else None
        if not isinstance(drone, LinkEventSource):
            return
        loop = self._loop

        def on_event(ev: LinkEvent) -> None:  # called on a zenoh thread
            data = self._tagged(drone_id, ev.as_dict())
            if loop is not None and not loop.is_closed():
                loop.call_soon_threadsafe(self.publish, "watchdog", data)

        try:
            self._links[drone_id] = (ctx, drone.subscribe_events(on_event))
        except Exception:
            log.exception("could not subscribe to %s's link events", drone_id)

    def _drop_link(self, drone_id: str) -> None:
        _, unsubscribe = self._links.pop(drone_id, (None, None))
        if callable(unsubscribe):
            with contextlib.suppress(Exception):
                unsubscribe()

    def _drop_links(self) -> None:
        for drone_id in list(self._links):
            self._drop_link(drone_id)


def _no_summary(drone_id: str) -> dict[str, Any]:
    return drone_facts(drone_id, online=False, executing=False, sky=None, queue=[], running=None)


def _read_drone(runtime: ToolRuntime) -> tuple[dict[str, Any] | None, bool]:
    """(state as JSON or None, link online) of one drone; in a worker thread."""
    ctx = runtime.context
    state = ctx.drone_state().model_dump(mode="json") if isinstance(ctx, ReportsDroneState) else None
    online = False
    telemetry = getattr(ctx.drone, "state", None) if isinstance(ctx, HasDrone) else None
    if callable(telemetry):  # the onboard node's latest message, fresh
        t = telemetry()
        online = t is not None and not getattr(t, "state_stale", False)
    return state, online


def _read_skies(runtimes: list[ToolRuntime]) -> dict[str, dict[str, Any]]:
    """Every drone's reservation in the fleet's sky (one snapshot per sky: the drones of a fleet share one)."""
    out: dict[str, dict[str, Any]] = {}
    seen: set[int] = set()
    for r in runtimes:
        sky = r.context.sky if isinstance(r.context, InFleetSky) else None
        if sky is None or id(sky) in seen:
            continue
        seen.add(id(sky))
        out.update(sky.snapshot())
    return out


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
            except TimeoutError:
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


DroneQuery = Annotated[str | None, Query(max_length=32, description="which drone's context (GET /drones lists "
                                                                   "them); left out: the first drone's")]


def _runtime(request: Request, drone: str | None) -> ToolRuntime:
    """The runtime of ``drone``, or the lead drone's where none is named (the top camera is the site's, so
    its picture and calibration are the same through any drone; the FPV is each drone's own)."""
    from server.fleet import UnknownDrone

    fleet: Fleet = request.app.state.fleet
    if drone is None:
        return fleet.lead
    try:
        return fleet.runtime(drone)
    except UnknownDrone as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from None


def _router(hub: LiveHub) -> APIRouter:
    router = APIRouter(tags=["dashboard"])

    @router.get("/", include_in_schema=False)
    async def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html",
                            headers={"Cache-Control": "no-cache"})

    @router.get("/dashboard/cameras", dependencies=[AuthDep],
                summary="Calibration of both views as 3x4 projection matrices, world [m] -> [col, row] [px], "
                        "and the arena's bounds [m]")
    async def cameras(request: Request, drone: DroneQuery = None) -> dict[str, Any]:
        ctx = _runtime(request, drone).context
        if not isinstance(ctx, CalibratedCameras):
            raise HTTPException(status.HTTP_404_NOT_FOUND, "this drone's context has no camera calibration")
        return await asyncio.to_thread(_calibration, ctx)

    @router.get("/dashboard/frame/{view}.png", dependencies=[AuthDep],
                summary="PNG of a view of the latest observation, with its id in the X-Observation-Id header",
                responses={200: {"content": {"image/png": {}}}})
    async def frame(view: Literal["fpv", "top"], request: Request, drone: DroneQuery = None) -> Response:
        ctx = _runtime(request, drone).context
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
