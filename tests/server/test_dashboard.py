"""The dashboard's server side against a real uvicorn on loopback: the page and its files, the live SSE feed
(token, hello snapshot, drone state, mission events through to 'finished'), camera calibration, and that the
feed's poller stops when nobody watches. The page itself runs in a real browser in tests/e2e/."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import httpx
import numpy as np
import pytest

from server.app import create_app
from server.dashboard import _camera_matrix, mount_dashboard
from tests.server.conftest import TOKEN, RunningServer, free_port, make_settings
from tests.server.fakes import FAKE_TOOLS, FakeContext, FakeDrone

AUTH = {"Authorization": f"Bearer {TOKEN}"}


def dashboard_app(tmp_path, ctx=None, **kw):
    app = create_app(make_settings(tmp_path, **kw), tools=FAKE_TOOLS, context=ctx or FakeContext())
    mount_dashboard(app)
    return app


class TopCameraContext(FakeContext):
    """The fake world plus a top camera calibration, like tools.context.ToolContext.camera(view)."""

    def camera(self, view: str):
        from world.camera import top_view_camera

        if view != "top":
            raise LookupError("no fpv observation")
        return top_view_camera(size_px=64)


def sse_events(response: httpx.Response) -> Iterator[tuple[str, dict]]:
    """(event, data) pairs of a text/event-stream response, as a browser parses them."""
    kind, data = "message", []
    for line in response.iter_lines():
        if line == "":
            if data:
                yield kind, json.loads("\n".join(data))
            kind, data = "message", []
        elif line.startswith(":"):
            continue
        elif line.startswith("event:"):
            kind = line[6:].strip()
        elif line.startswith("data:"):
            data.append(line[5:].lstrip())


@pytest.fixture
def server(tmp_path):
    with RunningServer(dashboard_app(tmp_path), free_port()) as srv:
        yield srv


def test_page_and_static_files_are_served(server):
    with httpx.Client(base_url=server.url, timeout=10) as anon:  # the page holds no data: no token needed
        page = anon.get("/")
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        for needle in ('id="instruction"', 'id="abort"', 'id="top-canvas"', 'id="fpv-canvas"', 'id="plan-table"',
                       'id="st-mode"', "/static/app.js", "/static/style.css"):
            assert needle in page.text, needle
        js = anon.get("/static/app.js")
        assert js.status_code == 200 and "javascript" in js.headers["content-type"]
        assert "/events/stream" in js.text and "Authorization" in js.text
        assert anon.get("/static/style.css").headers["content-type"].startswith("text/css")
        assert anon.get("/static/nothing.js").status_code == 404
        assert anon.get("/static/../dashboard.py").status_code == 404
        # the data behind it still needs the token
        assert anon.get("/events/stream").status_code == 401
        assert anon.get("/dashboard/cameras").status_code == 401
        assert anon.get("/healthz").status_code == 200  # and the API is untouched


def test_live_feed_streams_state_and_a_missions_events(server):
    with httpx.Client(base_url=server.url, headers=AUTH, timeout=30) as client, \
            client.stream("GET", "/events/stream") as stream:
        assert stream.status_code == 200 and stream.headers["content-type"].startswith("text/event-stream")
        events = sse_events(stream)
        kind, hello = next(events)
        assert kind == "hello"
        assert hello["drone_id"] == "drone0" and hello["missions"] == []
        assert hello["state"]["position"] == [0.0, -1.1, 0.0] and hello["state"]["mode"] == "hover"
        assert hello["mode"] == "hover" and hello["state"]["executing"] is False

        mid = client.post("/missions", json={"instruction": "find the drawer and the blue box",
                                             "agent": "offline"}).json()["id"]
        seen: dict[str, list] = {"state": [], "mission": [], "mission_event": [], "watchdog": []}
        deadline = time.monotonic() + 20
        for kind, data in events:
            seen.setdefault(kind, []).append(data)
            if kind == "mission_event" and data["kind"] == "finished":
                break
            assert time.monotonic() < deadline, "no 'finished' mission event within 20 s"
    assert seen["state"], "no drone state on the stream"
    statuses = [m["status"] for m in seen["mission"] if m["id"] == mid]
    assert statuses and statuses[-1] == "succeeded", statuses
    evs = [e for e in seen["mission_event"] if e["mission_id"] == mid]
    seqs = [e["seq"] for e in evs]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs) and seqs[0] == 1  # each event once, in order
    kinds = [e["kind"] for e in evs]
    assert kinds[:2] == ["queued", "started"] and kinds[-1] == "finished" and "progress" in kinds
    plan = next(e["data"]["result"] for e in evs if e["kind"] == "tool_result" and e["data"]["name"] == "plan_mission")
    assert [leg["target"] for leg in plan["legs"]] == ["drawer", "blue box"]
    # the REST record agrees with what the stream said
    rest = httpx.get(f"{server.url}/missions/{mid}", headers=AUTH).json()
    assert [e["seq"] for e in rest["events"]] == seqs and rest["status"] == "succeeded"


def test_a_late_page_gets_the_missions_in_its_snapshot(server):
    with httpx.Client(base_url=server.url, headers=AUTH, timeout=30) as client:
        mid = client.post("/missions", json={"instruction": "find the blue box", "agent": "offline"}).json()["id"]
        deadline = time.monotonic() + 20
        while client.get(f"/missions/{mid}").json()["status"] != "succeeded":
            assert time.monotonic() < deadline
            time.sleep(0.05)
        with client.stream("GET", "/events/stream") as stream:
            kind, hello = next(sse_events(stream))
    assert kind == "hello" and [(m["id"], m["status"]) for m in hello["missions"]] == [(mid, "succeeded")]


def test_poller_stops_when_the_last_page_leaves(tmp_path):
    app = dashboard_app(tmp_path)
    with RunningServer(app, free_port()) as srv, httpx.Client(base_url=srv.url, headers=AUTH, timeout=30) as c:
        with c.stream("GET", "/events/stream") as stream:
            # Keep the parser: a generator over iter_lines() dropped here closes the connection as it is
            # collected (httpcore closes a stream whose iterator gets GeneratorExit), and the server may see the
            # page leave before the asserts below look: that was this test's one-in-a-few failure.
            events = sse_events(stream)
            assert next(events)[0] == "hello"
            hub = app.state.dashboard_hub
            assert hub._task is not None and len(hub.subscribers) == 1
        deadline = time.monotonic() + 5  # the server notices the closed connection within about a second
        while hub.subscribers or hub._task is not None:
            assert time.monotonic() < deadline, "the live hub kept polling with nobody watching"
            time.sleep(0.05)


def test_cameras_endpoint_projects_like_the_camera(tmp_path):
    with RunningServer(dashboard_app(tmp_path, TopCameraContext()), free_port()) as srv:
        r = httpx.get(f"{srv.url}/dashboard/cameras", headers=AUTH, timeout=10)
    assert r.status_code == 200
    cams = r.json()
    assert set(cams["views"]) == {"top"}  # a view without calibration is left out, not an error
    assert cams["arena"] is None  # the fake world has no arena
    top = cams["views"]["top"]
    assert (top["width"], top["height"]) == (64, 64)
    from world.camera import top_view_camera

    cam = top_view_camera(size_px=64)
    pts = np.array([[0.0, 0.0, 0.0], [0.7, -0.4, 0.0], [-0.9, 0.8, 1.0]])
    px, _ = cam.project(pts)  # (row, col)
    hom = np.asarray(top["P"]) @ np.c_[pts, np.ones(len(pts))].T
    col_row = (hom[:2] / hom[2]).T
    np.testing.assert_allclose(col_row[:, ::-1], px, atol=1e-6)
    # and without any calibration: a clear 404
    with RunningServer(dashboard_app(tmp_path / "b"), free_port()) as srv:
        r = httpx.get(f"{srv.url}/dashboard/cameras", headers=AUTH, timeout=10)
    assert r.status_code == 404 and "calibration" in r.json()["detail"]


def test_camera_matrix_of_a_tilted_camera():
    from world.camera import fpv_camera

    cam = fpv_camera(np.array([0.2, -1.0, 0.8]), yaw=1.2)
    P = np.asarray(_camera_matrix(cam)["P"])
    pts = np.array([[0.2, 0.5, 0.0], [1.0, 0.0, 0.3]])
    px, depth = cam.project(pts)
    hom = P @ np.c_[pts, np.ones(2)].T
    np.testing.assert_allclose(hom[2], depth, rtol=1e-6)
    np.testing.assert_allclose((hom[:2] / hom[2]).T[:, ::-1], px, atol=1e-6)


def test_mount_is_idempotent_and_wins_over_a_static_root(tmp_path):
    """create_app mounts the dashboard already; mounting again changes nothing, and a catch-all static site
    mounted at '/' before it does not hide the page."""
    from fastapi import FastAPI
    from fastapi.staticfiles import StaticFiles

    app = dashboard_app(tmp_path)
    n = len(app.router.routes)
    mount_dashboard(app)
    assert len(app.router.routes) == n
    assert {"/events/stream", "/dashboard/cameras", "/dashboard/frame/{view}.png"} <= set(app.openapi()["paths"])

    other = tmp_path / "site"
    other.mkdir()
    (other / "index.html").write_text("<html>someone else's page</html>")
    (other / "extra.txt").write_text("still reachable")
    bare = FastAPI()
    bare.mount("/", StaticFiles(directory=str(other), html=True), name="site")
    mount_dashboard(bare)
    with RunningServer(bare, free_port()) as srv:
        page = httpx.get(f"{srv.url}/", timeout=10)
        assert page.status_code == 200 and 'id="instruction"' in page.text
        assert httpx.get(f"{srv.url}/static/app.js", timeout=10).status_code == 200
        assert httpx.get(f"{srv.url}/extra.txt", timeout=10).text == "still reachable"

class ObservingContext(FakeContext):
    """A fake world whose observations carry ids, like tools.context.ToolContext.observe."""

    def __init__(self) -> None:
        super().__init__()
        self.n = 0
        self.refreshes: list[bool] = []

    def observe(self, refresh: bool = True):
        self.refreshes.append(refresh)
        self.n += refresh or self.n == 0
        rgb = np.zeros((6, 8, 3), np.uint8)
        rgb[..., 0] = 10 * self.n  # red grows with the observation number
        return f"obs-{self.n}", type("Obs", (), {"fpv_rgb": rgb, "top_rgb": rgb[:4]})()


def test_frame_carries_its_observation_id_and_never_takes_a_new_one(tmp_path):
    import cv2

    ctx = ObservingContext()
    with RunningServer(dashboard_app(tmp_path, ctx), free_port()) as srv:
        for _ in range(2):
            r = httpx.get(f"{srv.url}/dashboard/frame/fpv.png", headers=AUTH, timeout=10)
            assert r.status_code == 200 and r.headers["x-observation-id"] == "obs-1"
        img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (6, 8, 3) and img[0, 0, 2] == 10  # BGR on disk: red channel last
        top = httpx.get(f"{srv.url}/dashboard/frame/top.png", headers=AUTH, timeout=10)
        assert cv2.imdecode(np.frombuffer(top.content, np.uint8), cv2.IMREAD_COLOR).shape == (4, 8, 3)
        assert httpx.get(f"{srv.url}/dashboard/frame/side.png", headers=AUTH, timeout=10).status_code == 422
        assert httpx.get(f"{srv.url}/dashboard/frame/fpv.png", timeout=10).status_code == 401
    assert ctx.refreshes and not any(ctx.refreshes)  # a page looking must not disturb a mission's observation
    # a context without observation ids still gets its picture, just without the header
    with RunningServer(dashboard_app(tmp_path / "b"), free_port()) as srv:
        r = httpx.get(f"{srv.url}/dashboard/frame/top.png", headers=AUTH, timeout=10)
    assert r.status_code == 200 and r.content[:4] == b"\x89PNG" and "x-observation-id" not in r.headers


def test_onboard_link_events_reach_the_stream_and_are_unsubscribed(tmp_path):
    import threading

    from drone_link.drone import LinkEvent

    ctx = FakeContext()
    ctx.drone = FakeDrone()
    with RunningServer(dashboard_app(tmp_path, ctx), free_port()) as srv, \
            httpx.Client(base_url=srv.url, headers=AUTH, timeout=30) as client, \
            client.stream("GET", "/events/stream") as stream:
        events = sse_events(stream)
        assert next(events)[0] == "hello"
        assert len(ctx.drone.callbacks) == 1
        ev = LinkEvent(t=3.5, kind="transition", from_mode="track", to_mode="hold", text="link lost: holding")
        threading.Thread(target=ctx.drone.callbacks[0], args=(ev,)).start()  # zenoh calls from its own thread
        deadline = time.monotonic() + 10
        for kind, data in events:
            if kind == "watchdog":
                break
            assert time.monotonic() < deadline, "the link event never reached the stream"
    assert data == {"t": 3.5, "kind": "transition", "from": "track", "to": "hold", "text": "link lost: holding"}
    deadline = time.monotonic() + 5
    while ctx.drone.callbacks:  # nobody watches any more: the hub let go of the link
        assert time.monotonic() < deadline, "the hub stayed subscribed to the link"
        time.sleep(0.05)


# ---- a fleet -----------------------------------------------------------------------------------------------------
class FakeSky:
    """``tools.navigation.sky.Sky.snapshot()``'s shape: each drone's reservation and whom it waits for."""

    def __init__(self, reservations: dict) -> None:
        self.reservations = reservations
        self.snapshots = 0

    def snapshot(self) -> dict:
        self.snapshots += 1
        return self.reservations


@dataclass
class FleetContext(FakeContext):
    """A fleet drone's fake context: the shared sky, a calibrated top camera over a 3 m arena, and pictures that
    say whose they are (green = 100 + tag)."""

    sky: Any = None
    tag: int = 0
    arena: Any = None

    def camera(self, view: str):
        from world.camera import top_view_camera

        if view != "top":
            raise LookupError("no fpv calibration")
        return top_view_camera(coverage_m=3.0, size_px=96)

    def view_png(self, view: str) -> bytes:
        import cv2

        img = np.zeros((96, 96, 3) if view == "top" else (48, 64, 3), np.uint8)
        img[..., 0 if view == "top" else 2] = 90  # top = blue-ish, fpv = red-ish (BGR)
        img[..., 1] = 100 + self.tag
        return cv2.imencode(".png", img)[1].tobytes()


SKY = {"drone0": {"kind": "path", "points": [[-1.0, -1.1, 0.5], [0.8, 0.6, 0.5]], "waiting_for": [],
                  "waiting_s": 0.0},
       "drone1": {"kind": "parked", "points": [[1.0, -1.1, 0.0]], "waiting_for": ["drone0"], "waiting_s": 1.5}}


def fleet_app(tmp_path, sky=None):
    from types import SimpleNamespace

    arena = SimpleNamespace(xmin=-1.5, xmax=1.5, ymin=-1.5, ymax=1.5)
    contexts = {"drone0": FleetContext(position=[-1.0, -1.1, 0.0], leg_time_s=0.6, sky=sky, tag=0, arena=arena),
                "drone1": FleetContext(position=[1.0, -1.1, 0.0], leg_time_s=0.6, sky=sky, tag=1, arena=arena)}
    return create_app(make_settings(tmp_path), tools=FAKE_TOOLS, contexts=contexts), contexts


def test_the_feed_carries_every_drone_of_a_fleet(tmp_path):
    sky = FakeSky(SKY)
    app, contexts = fleet_app(tmp_path, sky)
    with RunningServer(app, free_port()) as srv, \
            httpx.Client(base_url=srv.url, headers=AUTH, timeout=30) as client, \
            client.stream("GET", "/events/stream") as stream:
        events = sse_events(stream)
        kind, hello = next(events)
        assert kind == "hello"
        # what a one-drone page reads is the lead drone's
        assert hello["drone_id"] == "drone0" and hello["state"]["position"] == [-1.0, -1.1, 0.0]
        drones = {d["id"]: d for d in hello["drones"]}
        assert list(drones) == ["drone0", "drone1"]
        assert drones["drone1"]["state"]["position"] == [1.0, -1.1, 0.0]
        assert drones["drone1"]["state"]["drone_id"] == "drone1" and drones["drone1"]["mode"] == "hover"
        assert all(d["queue"] == [] and d["executing"] is False for d in drones.values())
        # the sky: drone0's leg, drone1 waiting for it
        assert drones["drone0"]["leg"] == SKY["drone0"] and drones["drone1"]["leg"] is None
        assert drones["drone1"]["sky"]["waiting_for"] == ["drone0"]

        # a long flight on drone0, another mission queued behind it, and one on drone1
        contexts["drone0"].leg_time_s = 30.0
        post = lambda text, drone: client.post("/missions", json={"instruction": text, "drone": drone,
                                                                  "agent": "offline"}).json()["id"]
        a, queued, b = post("find the blue box", "drone0"), post("find the drawer", "drone0"), \
            post("find the black box", "drone1")
        states: dict[str, list] = {"drone0": [], "drone1": []}
        facts: dict[str, dict] = {}
        deadline = time.monotonic() + 20
        for kind, data in events:
            if kind == "state":
                states[data["drone_id"]].append(data)
            elif kind == "drone":
                facts[data["id"]] = data
            if (facts.get("drone0", {}).get("queue") == [a, queued] and facts["drone0"]["executing"]
                    and facts["drone0"]["mission"] == a and all(states.values())):
                break
            assert time.monotonic() < deadline, f"drone0's queue never showed on the feed: {facts}"
        assert states["drone1"][-1]["position"][0] != states["drone0"][-1]["position"][0]
        assert b not in facts["drone0"]["queue"]
        # one sky snapshot a tick for the whole fleet, not one per drone
        ticks = len(states["drone0"])
        assert sky.snapshots <= ticks + 3, (sky.snapshots, ticks)

        # the top view is the lead's; each drone's FPV is its own
        def whose(path, **params):
            import cv2

            r = client.get(path, params=params)
            assert r.status_code == 200, r.text
            return int(cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)[0, 0, 1]) - 100

        assert (whose("/dashboard/frame/top.png"), whose("/dashboard/frame/fpv.png")) == (0, 0)
        assert whose("/dashboard/frame/fpv.png", drone="drone1") == 1
        r = client.get("/dashboard/frame/fpv.png", params={"drone": "drone9"})
        assert r.status_code == 404 and "drone0, drone1" in r.json()["detail"]
        for mid in (queued, a):
            client.post(f"/missions/{mid}/abort", json={"reason": "test over"})


COUNT_COLOUR = """(hex) => {  // pixels of the top view's canvas within a small distance of a colour
  const c = document.getElementById('top-canvas'), d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  const [r, g, b] = [1, 3, 5].map((i) => parseInt(hex.slice(i, i + 2), 16));
  let n = 0;
  for (let i = 0; i < d.length; i += 4) n += Math.abs(d[i] - r) + Math.abs(d[i + 1] - g) + Math.abs(d[i + 2] - b) < 24;
  return n;
}"""


def test_the_page_shows_every_drone_of_a_fleet(tmp_path):
    """The page in headless Chromium (where it is installed): a row per drone with its state, sky and queue, the
    FPV selector, and the selected drone's state in the Drone card."""
    import os
    from pathlib import Path

    chromium = Path(os.environ.get("AD_CHROMIUM", "/usr/bin/chromium"))
    if not chromium.exists():
        pytest.skip(f"no Chromium at {chromium}: run scripts/install-browser.sh")
    sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright for Python is not installed")
    app, contexts = fleet_app(tmp_path, FakeSky(SKY))
    contexts["drone1"].leg_time_s = 30.0
    with RunningServer(app, free_port()) as srv, sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(chromium), headless=True,
                                     args=["--no-sandbox", "--disable-gpu", "--no-first-run"])
        page = browser.new_page(viewport={"width": 1440, "height": 1000})
        errors: list[str] = []
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        mid = httpx.post(f"{srv.url}/missions", headers=AUTH, timeout=10,
                         json={"instruction": "find the black box", "drone": "drone1", "agent": "offline"}).json()["id"]
        page.goto(f"{srv.url}/?token={TOKEN}")
        page.wait_for_function("document.querySelectorAll('#fleet-body .drone-row[data-drone]').length === 2", timeout=10_000)
        page.wait_for_function("document.querySelector('#fleet-body .drone-row[data-drone=drone1]').textContent"
                               ".includes('find the black box')", timeout=10_000)
        assert page.text_content("#drone-id") == "drone0 · drone1"
        rows = page.eval_on_selector_all("#fleet-body .drone-row[data-drone]", "rs => rs.map(r => r.textContent)")
        assert rows[0].startswith("drone0hover") and "-1.00, -1.10, 0.00" in rows[0] and "→ 0.80, 0.60" in rows[0]
        assert rows[1].startswith("drone1hover") and "waiting for drone0" in rows[1]
        assert page.is_visible("#fpv-drones") and page.text_content("#st-drone") == "drone0"
        # the map: each drone's disc and label in its own colour
        page.wait_for_function(f"({COUNT_COLOUR})('#c792ea') > 40 && ({COUNT_COLOUR})('#3ecf8e') > 40",
                               timeout=10_000)
        page.click("#fpv-drone button[data-drone=drone1]")
        page.wait_for_function("document.getElementById('st-pos').textContent.startsWith('1.00')", timeout=5_000)
        assert page.text_content("#st-drone") == "drone1"
        page.wait_for_function("document.querySelector('#fleet-body .drone-row.sel').dataset.drone === 'drone1'",
                               timeout=5_000)
        shot = os.environ.get("AD_DASHBOARD_SHOT")  # where a person wants to look at it
        if shot:
            page.wait_for_timeout(500)
            page.screenshot(path=shot, full_page=True)
        httpx.post(f"{srv.url}/missions/{mid}/abort", headers=AUTH, json={"reason": "test over"}, timeout=10)
        page.close()
        browser.close()
    assert errors == [], errors
