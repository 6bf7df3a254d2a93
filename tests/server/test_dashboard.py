"""The dashboard's server side against a real uvicorn on loopback: the page and its files, the live SSE feed
(token, hello snapshot, drone state, mission events through to 'finished'), camera calibration, and that the
feed's poller stops when nobody watches. The page itself runs in a real browser in tests/e2e/."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator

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
            assert next(sse_events(stream))[0] == "hello"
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
