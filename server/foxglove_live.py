"""Live flights in Foxglove: ``serve --foxglove [PORT]`` and ``demo --foxglove [PORT]``.

A foxglove-sdk WebSocket server streams the channels of the flight records (``server/flight_record.py``, the same
topics, ROS 2 schemas and CDR bytes) while a mission flies: open Foxglove, connect to ``ws://127.0.0.1:8765`` and
load ``docs/foxglove/layout.json``. Every recorder in the process publishes to it
(``server.flight_record.current_live``).

The SDK's server listens on loopback only, on a port of its own; clients reach it through a small front
(:class:`_Front`) that
- accepts both names of the protocol: ``foxglove.sdk.v1`` (today's SDK and Foxglove app) and
  ``foxglove.websocket.v1`` (the same protocol under its earlier name, which ws-protocol clients, Lichtblick and
  older Foxglove apps ask for);
- beyond loopback, admits only clients that carry the server's API token (``AD_API_TOKEN``), as a ``token`` query
  parameter (``ws://host:8765/?token=...``: what a browser client can send) or an ``Authorization: Bearer``
  header; without a token configured it refuses to bind beyond loopback at all.
The server offers no client publishing, services or parameters: nothing reaches the drone through it.
"""

from __future__ import annotations

import argparse
import asyncio
import hmac
import json
import logging
import queue
import sys
import threading
from collections.abc import Callable, Iterable
from http import HTTPStatus
from typing import Any, Self
from urllib.parse import parse_qs, urlsplit

from server.flight_record import MISSION_EVENTS_TOPIC, Layout, current_live, use_live
from server.ros2_msgdefs import MSGDEFS
from server.settings import DEFAULT_DRONE_ID, UnsafeBinding, is_loopback

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765  # Foxglove's usual WebSocket port
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
SDK_SUBPROTOCOL = "foxglove.sdk.v1"


class FoxgloveLive:
    """One live Foxglove server: channels by topic (created on first use, or advertised up front for a drone),
    the last message of each latched channel (re-sent when a client subscribes, so a late client still sees the
    arena and the planned paths)."""

    def __init__(self, *, host: str = "127.0.0.1", port: int = DEFAULT_PORT, token: str | None = None,
                 drone_ids: Iterable[str] = (DEFAULT_DRONE_ID,), name: str = "AgenticDiffusion") -> None:
        if not is_loopback(host) and not token:
            raise UnsafeBinding(f"refusing to serve Foxglove on {host!r} without an API token: anyone who can reach "
                                "it could watch the cameras. Set AD_API_TOKEN=<long random string> (clients then "
                                "connect to ws://HOST:PORT/?token=...) or bind 127.0.0.1.")
        import foxglove
        from foxglove.websocket import ServerListener

        self._foxglove = foxglove
        self.context = foxglove.Context()
        self._channels: dict[str, Any] = {}
        self._latched: dict[str, tuple[bytes, int]] = {}
        self._lock = threading.Lock()
        self._resend: queue.Queue[str | None] = queue.Queue()
        live = self

        self._subscribers: dict[str, int] = {}

        class Listener(ServerListener):
            def on_subscribe(self, client: Any, channel: Any) -> None:
                with live._lock:
                    live._subscribers[channel.topic] = live._subscribers.get(channel.topic, 0) + 1
                live._resend.put(channel.topic)  # re-sent off the server's thread

            def on_unsubscribe(self, client: Any, channel: Any) -> None:
                with live._lock:
                    live._subscribers[channel.topic] = max(0, live._subscribers.get(channel.topic, 0) - 1)

        self._sdk = foxglove.start_server(name=name, host="127.0.0.1", port=0, context=self.context,
                                          server_listener=Listener())
        try:
            self._front = _Front(host, port, self._sdk.port, None if is_loopback(host) else token)
        except BaseException:
            self._sdk.stop()
            raise
        self.host, self.port = host, self._front.port
        self._resender = threading.Thread(target=self._resend_latched, name="foxglove-latched", daemon=True)
        self._resender.start()
        drone_ids = list(drone_ids)
        for drone_id in drone_ids:
            self.advertise(drone_id)
        if len(drone_ids) > 1:  # a fleet's missions: their own events, beside each drone's
            self._channel(MISSION_EVENTS_TOPIC, Layout().schema("events"))

    @property
    def refused(self) -> int:
        """Clients refused for want of the API token (each also logged at WARNING)."""
        return self._front.refused

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def advertise(self, drone_id: str) -> None:
        """Create a drone's channels now, so a client sees them (and can subscribe) before a mission starts (the
        arena's, shared by a fleet's drones, once)."""
        for topic, schema in Layout(drone_id).channels().values():
            self._channel(topic, schema)

    def subscribers(self, topic: str) -> int:
        """How many clients subscribe to ``topic`` now (the protocol acknowledges no subscription: this does)."""
        with self._lock:
            return self._subscribers.get(topic, 0)

    def _channel(self, topic: str, schema: str) -> Any:
        with self._lock:
            ch = self._channels.get(topic)
            if ch is None:
                fg = self._foxglove
                ch = self._channels[topic] = fg.Channel(
                    topic, message_encoding="cdr", context=self.context,
                    schema=fg.Schema(name=schema, encoding="ros2msg", data=MSGDEFS[schema].encode()))
            return ch

    def publish(self, topic: str, schema: str, data: bytes, *, log_time: int, latched: bool = False) -> None:
        """One CDR message on ``topic`` (the recorder's bytes, as they go into the file)."""
        ch = self._channel(topic, schema)
        if latched:
            with self._lock:
                self._latched[topic] = (data, log_time)
        ch.log(data, log_time=log_time)

    def _resend_latched(self) -> None:
        while (topic := self._resend.get()) is not None:
            with self._lock:
                last, ch = self._latched.get(topic), self._channels.get(topic)
            if last is not None and ch is not None:
                ch.log(last[0], log_time=last[1])

    def stop(self) -> None:
        if current_live() is self:
            use_live(None)
        self._resend.put(None)
        self._front.stop()
        self._sdk.stop()

    def install(self) -> FoxgloveLive:
        """Make this the process's live server: every flight recorder streams to it."""
        use_live(self)
        return self

    def __enter__(self) -> Self:
        return self.install()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class _Front:
    """The clients' side of the live server: a WebSocket relay, on its own thread and event loop, in front of the
    SDK's loopback server. It checks the token (when one is required) before the handshake, negotiates either
    protocol name and then passes every frame through unchanged, both ways."""

    def __init__(self, host: str, port: int, upstream_port: int, token: str | None) -> None:
        self.upstream = f"ws://127.0.0.1:{upstream_port}"
        self.token = token
        self.loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._server: Any = None
        self.port = 0
        self.refused = 0  # handshakes without the token: counted, and each one logged
        self._thread = threading.Thread(target=self._run, args=(host, port), name="foxglove-front", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            raise self._error

    def _run(self, host: str, port: int) -> None:
        asyncio.set_event_loop(self.loop)
        try:
            self.loop.run_until_complete(self._start(host, port))
        except BaseException as e:  # noqa: BLE001 - handed to the starting thread
            self._error = e
            self._ready.set()
            return
        self._ready.set()
        self.loop.run_forever()

    async def _start(self, host: str, port: int) -> None:
        from websockets.asyncio.server import serve

        # images are larger than websockets' 1 MiB default; compression would only cost CPU on PNG and CDR
        self._server = await serve(self._relay, host, port, subprotocols=list(SUBPROTOCOLS),
                                   process_request=self._admit, max_size=None, compression=None,
                                   server_header="AgenticDiffusion")
        self.port = self._server.sockets[0].getsockname()[1]

    def _admit(self, connection: Any, request: Any) -> Any:
        if self.token is None:
            return None
        offered = parse_qs(urlsplit(request.path).query).get("token", [""])[-1]
        auth = request.headers.get("Authorization", "")
        if auth.lower().startswith("bearer "):
            offered = offered or auth[7:].strip()
        if offered and hmac.compare_digest(offered.encode(), self.token.encode()):
            return None
        self.refused += 1
        log.warning("Foxglove live server: refused a client without the API token (%s; %d refused so far)",
                    connection.remote_address, self.refused)
        return connection.respond(HTTPStatus.UNAUTHORIZED, "this live server needs the API token: connect to "
                                                           "ws://HOST:PORT/?token=<AD_API_TOKEN>\n")

    async def _relay(self, client: Any) -> None:
        from websockets.asyncio.client import connect
        from websockets.exceptions import ConnectionClosed

        async def pump(src: Any, dst: Any) -> None:
            async for frame in src:
                await dst.send(frame)

        try:
            async with connect(self.upstream, subprotocols=[SDK_SUBPROTOCOL], max_size=None, compression=None,
                               open_timeout=5) as upstream:
                tasks = [asyncio.create_task(pump(client, upstream)), asyncio.create_task(pump(upstream, client))]
                _, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
                for task in pending:
                    task.cancel()
        except (ConnectionClosed, OSError, TimeoutError):
            pass  # one side went away: the other closes with it

    def stop(self) -> None:
        async def close() -> None:
            if self._server is not None:
                self._server.close()
                await self._server.wait_closed()

        if self.loop.is_running():
            asyncio.run_coroutine_threadsafe(close(), self.loop).result(10)
            self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(5)


# ---- the --foxglove flag ---------------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--foxglove", nargs="?", type=int, const=DEFAULT_PORT, default=None, metavar="PORT",
                        help=f"stream the flight live to Foxglove over WebSocket (default port {DEFAULT_PORT}; "
                             "docs/foxglove/)")
    parser.add_argument("--foxglove-host", default="127.0.0.1",
                        help="bind address of the live Foxglove server (default 127.0.0.1); beyond loopback needs "
                             "AD_API_TOKEN, which clients pass as ?token=...")


def run_with(args: argparse.Namespace, run: Callable[[argparse.Namespace], int]) -> int:
    """``run(args)`` with the live server of ``--foxglove`` up around it (when asked for)."""
    if getattr(args, "foxglove", None) is None:
        return run(args)
    from server.settings import get_settings

    settings = get_settings()
    try:
        live = FoxgloveLive(host=args.foxglove_host, port=args.foxglove, token=settings.token(),
                            drone_ids=(settings.drone_id,))
    except (UnsafeBinding, OSError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"foxglove: live on {live.url} (layout: docs/foxglove/layout.json)", file=sys.stderr)
    with live:
        return run(args)


# ---- the layout shipped in docs/foxglove/ ----------------------------------------------------------------------

def foxglove_layout(drone_id: str = DEFAULT_DRONE_ID) -> str:
    """The Foxglove layout of ``docs/foxglove/layout.json`` (JSON): the 3D arena with the drone, its planned,
    reference and flown paths; both cameras; speed and NMPC diagnostics; the mission's events. Built on the SDK's
    layout types, from the same topics the recorder writes, so the two cannot drift apart (a test compares them)."""
    import foxglove.layouts as fl

    lay = Layout(drone_id)
    t = lay.topic
    visible = fl.BaseRendererBaseSettings(visible=True)
    three_d = fl.ThreeDeePanel(title="arena", config=fl.ThreeDeeConfig(
        fixed_frame="world", follow_mode="follow-none",
        camera_state=fl.ThreeDeeCameraState(distance=6.0, perspective=True, phi=50.0, target=(0.0, 0.0, 0.5),
                                            theta_offset=45.0),
        topics={t("arena"): fl.BaseRendererRosMarkerTopicSettings(visible=True),
                t("tracked_markers"): fl.BaseRendererRosMarkerTopicSettings(visible=True),
                t("planned"): fl.BaseRendererPosesTopicSettings(visible=True, type="line", line_width=0.03,
                                                                gradient=("#3fa7ffff", "#3fa7ffff")),
                t("preview"): fl.BaseRendererPosesTopicSettings(visible=True, type="line", line_width=0.02,
                                                                gradient=("#a0a0a0ff", "#a0a0a0ff")),
                t("reference_path"): fl.BaseRendererPosesTopicSettings(visible=True, type="line", line_width=0.02,
                                                                       gradient=("#ffd54fff", "#ffd54fff")),
                t("flown"): fl.BaseRendererPosesTopicSettings(visible=True, type="line", line_width=0.03,
                                                              gradient=("#ff5252ff", "#ff5252ff")),
                t("pose"): fl.BaseRendererPoseTopicSettings(visible=True, type="arrow", color="#ff5252ff"),
                t("reference"): visible,
                t("top_image"): fl.BaseRendererCameraTopicSettings(visible=False),
                t("fpv_image"): fl.BaseRendererCameraTopicSettings(visible=False)}))
    top = fl.ImagePanel(title="top view", config=fl.ImageConfig(image_mode=fl.ImageModeConfig(
        image_topic=t("top_image"), calibration_topic=t("top_info"))))
    fpv = fl.ImagePanel(title=f"{drone_id} FPV", config=fl.ImageConfig(image_mode=fl.ImageModeConfig(
        image_topic=t("fpv_image"), calibration_topic=t("fpv_info"))))
    speed = fl.PlotPanel(title="body velocity [m/s]", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=f"{t('odom')}.twist.twist.linear.{axis}", label=f"v{axis}") for axis in "xyz"]))
    diagnostics = fl.DiagnosticsSummaryPanel(title="NMPC: mode, solve time", config=fl.DiagnosticsSummaryConfig(
        topic_to_render=t("diagnostics")))
    events = fl.RawMessagesPanel(title="events", config=fl.RawMessagesConfig(topic_path=f"{t('events')}.data"))
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=three_d),
        fl.SplitItem(proportion=2, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(content=top), fl.SplitItem(content=fpv),
            fl.SplitItem(content=fl.TabContainer(tabs=[
                fl.TabItem(title="velocity", content=speed), fl.TabItem(title="diagnostics", content=diagnostics),
                fl.TabItem(title="events", content=events)]))]))]))
    return json.dumps(json.loads(layout.to_json()), indent=2) + "\n"
