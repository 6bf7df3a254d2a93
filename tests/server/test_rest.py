"""REST against a real uvicorn on a free loopback port, with real SQLite in tmp_path (tools are the small
stand-ins of fakes.py; test_real_tools.py runs the real ones)."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import httpx
import pytest
from mcap.reader import make_reader

from server.app import create_app
from server.settings import Settings, UnsafeBinding
from server.store import MissionStore
from tests.server.conftest import TOKEN, RunningServer, free_port, make_settings
from tests.server.fakes import FAKE_TOOLS, FakeContext

AUTH = {"Authorization": f"Bearer {TOKEN}"}
REPO = Path(__file__).resolve().parents[2]


def _app(tmp_path, ctx=None, **kw):
    return create_app(make_settings(tmp_path, **kw), tools=FAKE_TOOLS, context=ctx or FakeContext())


def _wait(client, mission_id, until=("succeeded", "failed", "aborted", "interrupted"), timeout=20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = client.get(f"/missions/{mission_id}").json()
        if m["status"] in until:
            return m
        time.sleep(0.05)
    raise AssertionError(f"mission {mission_id} stayed {m['status']}")


@pytest.fixture
def server(tmp_path):
    with RunningServer(_app(tmp_path), free_port()) as srv:
        yield srv


@pytest.fixture
def client(server):
    with httpx.Client(base_url=server.url, headers=AUTH, timeout=30) as c:
        yield c


def test_token_required_everywhere_but_health(server):
    with httpx.Client(base_url=server.url, timeout=10) as anon:
        assert anon.get("/healthz").status_code == 200
        for method, path in [("GET", "/missions"), ("POST", "/missions"), ("GET", "/missions/m-x"),
                             ("POST", "/chat"), ("GET", "/observations/top.png"), ("POST", "/mcp")]:
            r = anon.request(method, path, json={})
            assert r.status_code == 401, (method, path, r.status_code)
            assert r.headers["www-authenticate"].startswith("Bearer")
        r = anon.get("/missions", headers={"Authorization": "Bearer wrong-token"})
        assert r.status_code == 401
        r = anon.get("/missions", headers={"Authorization": f"Basic {TOKEN}"})
        assert r.status_code == 401


def test_malformed_bodies_are_422(client):
    assert client.post("/missions", json={}).status_code == 422
    assert client.post("/missions", json={"instruction": ""}).status_code == 422
    assert client.post("/missions", json={"instruction": "find x", "agent": "gpt"}).status_code == 422
    assert client.post("/missions", json={"instruction": "find x", "geofence": 99}).status_code == 422  # no extras
    assert client.post("/missions", content=b"{not json", headers={"content-type": "application/json"}).status_code == 422
    r = client.post("/chat", json={"message": "x" * 3000})
    assert r.status_code == 422 and "message" in r.text


def test_body_size_bounded(client):
    r = client.post("/missions", content=b"x" * 1_100_000, headers={"content-type": "application/json"})
    assert r.status_code == 413


def test_mission_lifecycle(client):
    r = client.post("/missions", json={"instruction": "find the drawer and the blue box.", "agent": "offline"})
    assert r.status_code == 202
    mid = r.json()["id"]
    assert r.headers["location"] == f"/missions/{mid}"
    m = _wait(client, mid)
    assert m["status"] == "succeeded", m
    assert [leg["target"] for leg in m["plan"]["legs"]] == ["drawer", "blue box"]
    assert m["result"]["success"] is True
    kinds = [e["kind"] for e in m["events"]]
    assert kinds[:3] == ["queued", "started", "parsed"] and kinds[-1] == "finished"
    assert kinds.count("tool_call") == kinds.count("tool_result") == 7
    assert "progress" in kinds
    assert {"fpv.png", "top.png", "paths.png", "report.md", "events.jsonl"} <= set(m["artifacts"])
    png = client.get(f"/missions/{mid}/artifacts/paths.png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png" and png.content[:4] == b"\x89PNG"
    assert client.get(f"/missions/{mid}/artifacts/..%2Fsecret.png").status_code == 404
    assert client.get(f"/missions/{mid}/artifacts/nothing.png").status_code == 404
    # the mission's flight record: these fake tools have no cameras, so it holds the tool results and events
    record = client.get(f"/missions/{mid}/artifacts/flight.mcap")
    assert record.status_code == 200 and record.content[:8] == b"\x89MCAP0\r\n"
    summary = make_reader(io.BytesIO(record.content), validate_crcs=True).get_summary()
    topics = {ch.topic for ch in summary.channels.values()}
    assert {"/drone0/events", "/drone0/path/planned", "/drone0/path/preview"} <= topics  # the drone's namespace
    listed = client.get("/missions").json()
    assert listed["total"] == 1 and listed["missions"][0]["id"] == mid
    assert client.get("/missions/m-unknown").status_code == 404


def test_idempotency_key(client):
    body = {"instruction": "find the drawer", "agent": "offline"}
    a = client.post("/missions", json=body, headers={"Idempotency-Key": "k-1"})
    b = client.post("/missions", json=body, headers={"Idempotency-Key": "k-1"})
    assert a.status_code == 202 and b.status_code == 200
    assert a.json()["id"] == b.json()["id"]
    c = client.post("/missions", json={**body, "instruction": "find the blue box"}, headers={"Idempotency-Key": "k-1"})
    assert c.status_code == 409
    _wait(client, a.json()["id"])
    assert client.get("/missions").json()["total"] == 1


def test_abort_running_mission(tmp_path):
    ctx = FakeContext(leg_time_s=30.0)
    with RunningServer(_app(tmp_path, ctx), free_port()) as srv, \
            httpx.Client(base_url=srv.url, headers=AUTH, timeout=30) as client:
        mid = client.post("/missions", json={"instruction": "find the drawer", "agent": "offline"}).json()["id"]
        deadline = time.monotonic() + 10
        while not any(e["kind"] == "progress" for e in client.get(f"/missions/{mid}").json()["events"]):
            assert time.monotonic() < deadline
            time.sleep(0.05)
        t0 = time.monotonic()
        r = client.post(f"/missions/{mid}/abort", json={"reason": "operator"})
        assert r.status_code == 200 and r.json()["status"] == "aborted"
        assert time.monotonic() - t0 < 5  # did not wait for the 30 s leg
        assert ctx.abort_event.is_set()
        assert client.post(f"/missions/{mid}/abort").status_code == 409
        # the drone is free again for the next mission
        ctx.leg_time_s = 0.02
        mid2 = client.post("/missions", json={"instruction": "find the blue box", "agent": "offline"}).json()["id"]
        assert _wait(client, mid2)["status"] == "succeeded"


def test_missions_queue_one_per_drone(tmp_path):
    ctx = FakeContext(leg_time_s=0.4)
    with RunningServer(_app(tmp_path, ctx), free_port()) as srv, \
            httpx.Client(base_url=srv.url, headers=AUTH, timeout=30) as client:
        ids = [client.post("/missions", json={"instruction": t, "agent": "offline"}).json()["id"]
               for t in ("find the drawer", "find the blue box")]
        assert client.get(f"/missions/{ids[1]}").json()["status"] == "queued"
        done = [_wait(client, i) for i in ids]
    assert [m["status"] for m in done] == ["succeeded", "succeeded"]
    first_end = max(e["t"] for e in done[0]["events"])
    second_start = next(e["t"] for e in done[1]["events"] if e["kind"] == "started")
    assert second_start >= first_end - 1e-3  # the second flight started after the first one finished


def test_chat_session_follow_up(client):
    r = client.post("/chat", json={"message": "find the blue box, fire extinguisher, and the black box.",
                                   "agent": "offline"})
    assert r.status_code == 200, r.text
    first = r.json()
    assert first["status"] == "succeeded" and first["turns"] == 1
    r = client.post("/chat", json={"message": "find the drawer", "session_id": first["session_id"]})
    second = r.json()
    assert second["status"] == "succeeded" and second["turns"] == 2 and "drawer" in second["reply"]
    m = client.get(f"/missions/{second['mission_id']}").json()
    assert m["session_id"] == first["session_id"] and [leg["target"] for leg in m["plan"]["legs"]] == ["drawer"]
    assert client.post("/chat", json={"message": "hi", "session_id": "s-nope"}).status_code == 404


def test_claude_unavailable_without_key(client):
    r = client.post("/missions", json={"instruction": "find the drawer", "agent": "claude"})
    assert r.status_code == 422 and "ANTHROPIC_API_KEY" in r.text
    r = client.post("/missions", json={"instruction": "find the drawer", "drone_id": "drone9"})
    assert r.status_code == 422 and "drone0" in r.text


def test_unknown_scenario_is_422_and_a_known_one_loads(tmp_path):
    built = []

    def factory(spec):
        built.append(spec)
        return FakeContext()

    app = create_app(make_settings(tmp_path), tools=FAKE_TOOLS, context_factory=factory)
    with RunningServer(app, free_port()) as srv, httpx.Client(base_url=srv.url, headers=AUTH, timeout=30) as c:
        r = c.post("/missions", json={"instruction": "find the drawer", "scenario": "scenario99"})
        assert r.status_code == 422 and "scenario1" in r.text  # the message lists the known scenarios
        r = c.post("/missions", json={"instruction": "find the drawer", "agent": "offline", "scenario": "scenario2",
                                      "seed": 3})
        m = _wait(c, r.json()["id"])
        assert m["status"] == "succeeded"
        assert any(e["kind"] == "world" and e["data"] == {"scenario": "scenario2", "seed": 3} for e in m["events"])
        assert c.get("/healthz").json()["world"] == {"scenario": "scenario2", "seed": 3}
    assert [b.model_dump() for b in built] == [{"scenario": None, "seed": 0}, {"scenario": "scenario2", "seed": 3}]


def test_observation_pngs_and_openapi(client):
    for view in ("fpv", "top"):
        r = client.get(f"/observations/{view}.png")
        assert r.status_code == 200 and r.content[:4] == b"\x89PNG"
    assert client.get("/observations/side.png").status_code == 422
    spec = client.get("/openapi.json").json()
    assert {"/missions", "/missions/{mission_id}", "/missions/{mission_id}/abort", "/chat",
            "/observations/{view}.png", "/healthz"} <= set(spec["paths"])
    assert "MissionCreate" in spec["components"]["schemas"] and "MissionPublic" in spec["components"]["schemas"]
    health = client.get("/healthz").json()
    assert health["status"] == "ok" and "execute_mission" in health["tools"]


def test_refuses_to_bind_beyond_loopback_without_token(tmp_path):
    with pytest.raises(UnsafeBinding, match="AD_API_TOKEN"):
        create_app(Settings(host="0.0.0.0", db_path=tmp_path / "x.db"), tools=FAKE_TOOLS, context=FakeContext())
    create_app(Settings(host="0.0.0.0", api_token="t" * 24, db_path=tmp_path / "x.db"), tools=FAKE_TOOLS,
               context=FakeContext())  # with a token it is allowed
    create_app(Settings(host="127.0.0.1", db_path=tmp_path / "x.db"), tools=FAKE_TOOLS, context=FakeContext())


SERVE = textwrap.dedent("""
    import sys
    sys.path.insert(0, {repo!r})
    import uvicorn
    from server.app import create_app
    from server.settings import Settings
    from tests.server.fakes import FAKE_TOOLS, FakeContext
    settings = Settings(api_token={token!r}, db_path={db!r}, artifacts_dir={art!r})
    app = create_app(settings, tools=FAKE_TOOLS, context=FakeContext(leg_time_s={leg}))
    uvicorn.run(app, host="127.0.0.1", port={port}, log_level="warning")
""")


def _spawn(tmp_path, port, leg):
    script = SERVE.format(repo=str(REPO), token=TOKEN, db=str(tmp_path / "m.sqlite3"), art=str(tmp_path / "art"),
                          leg=leg, port=port)
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)})
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200:
                return proc
        except httpx.HTTPError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError("server process did not start")
        time.sleep(0.1)


def test_restart_keeps_missions_and_marks_in_flight_interrupted(tmp_path):
    """A server killed mid-flight (SIGKILL: no chance to clean up) and started again on the same SQLite file."""
    port = free_port()
    proc = _spawn(tmp_path, port, leg=30.0)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=AUTH, timeout=30) as c:
            # a mission that ends quickly (an unknown target), then one in flight and one queued behind it
            done_id = c.post("/missions", json={"instruction": "find the unicorn", "agent": "offline"}).json()["id"]
            _wait(c, done_id, until=("failed",))
            flying = c.post("/missions", json={"instruction": "find the drawer", "agent": "offline"}).json()["id"]
            _wait(c, flying, until=("running",))
            deadline = time.monotonic() + 10
            while not any(e["kind"] == "progress" for e in c.get(f"/missions/{flying}").json()["events"]):
                assert time.monotonic() < deadline
                time.sleep(0.05)
            queued = c.post("/missions", json={"instruction": "find the blue box", "agent": "offline"}).json()["id"]
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)

    # the restarted server (in this process: only the first one needed to be killable) on the same SQLite file
    app = create_app(make_settings(tmp_path, db_path=tmp_path / "m.sqlite3", artifacts_dir=tmp_path / "art"),
                     tools=FAKE_TOOLS, context=FakeContext())
    with RunningServer(app, free_port()) as srv, httpx.Client(base_url=srv.url, headers=AUTH, timeout=30) as c:
        listed = {m["id"]: m["status"] for m in c.get("/missions").json()["missions"]}
        assert listed == {done_id: "failed", flying: "interrupted", queued: "interrupted"}
        m = c.get(f"/missions/{flying}").json()
        assert m["events"][-1]["kind"] == "interrupted"
        assert any(e["kind"] == "tool_call" for e in m["events"])  # the history before the crash survived
        new = c.post("/missions", json={"instruction": "find the drawer", "agent": "offline"}).json()["id"]
        assert _wait(c, new)["status"] == "succeeded"
    store = MissionStore(tmp_path / "m.sqlite3")
    assert store.journal_mode == "wal"
    assert store.count_missions() == 4
    store.close()


def test_claude_mission_over_rest_records_token_use(tmp_path):
    import httpx2
    from anthropic import AsyncAnthropic

    from tests.server.test_agents import ScriptedModel

    model = ScriptedModel()
    anthropic_client = AsyncAnthropic(api_key="sk-test", base_url="http://anthropic.test", max_retries=0,
                                      http_client=httpx2.AsyncClient(transport=httpx2.MockTransport(model)))
    app = create_app(make_settings(tmp_path), tools=FAKE_TOOLS, context=FakeContext(),
                     anthropic_client=anthropic_client)
    with RunningServer(app, free_port()) as srv, httpx.Client(base_url=srv.url, headers=AUTH, timeout=30) as c:
        r = c.post("/missions", json={"instruction": "find the drawer and the blue box", "agent": "claude"})
        assert r.status_code == 202, r.text
        m = _wait(c, r.json()["id"])
    assert m["status"] == "succeeded" and m["agent"] == "claude"
    assert m["usage"]["iterations"] == 7 and m["usage"]["input_tokens"] == sum(1000 + n for n in range(1, 8))
    assert m["reply"] == "Done: reached the drawer, then the blue box."
    errors = [e for e in m["events"] if e["kind"] == "tool_result" and e["data"]["is_error"]]
    assert len(errors) == 1 and errors[0]["data"]["name"] == "ground"  # the invalid call, recovered from
    assert model.requests[0]["model"] == "claude-sonnet-4-6"
    system = model.requests[0]["system"][0]["text"]  # prompts/system.md + tool_guidance.md, loaded at run time
    assert "never an" in system and "Tool guidance" in system and "rank_candidates" in system


def test_live_streams_of_drone_state_and_mission_events(tmp_path):
    app = create_app(make_settings(tmp_path), tools=FAKE_TOOLS, context=FakeContext())
    with RunningServer(app, free_port()) as srv, httpx.Client(base_url=srv.url, headers=AUTH, timeout=30) as c:
        state = c.get("/drone/state").json()
        assert state["position"] == [0.0, -1.1, 0.0] and state["executing"] is False
        mid = c.post("/missions", json={"instruction": "find the drawer", "agent": "offline"}).json()["id"]
        kinds = []
        with c.stream("GET", f"/missions/{mid}/events/stream") as r:
            assert r.headers["content-type"].startswith("text/event-stream")
            for line in r.iter_lines():
                if line.startswith("event: "):
                    kinds.append(line[7:])
        assert kinds[0] == "queued" and kinds[-1] == "end" and "finished" in kinds and "progress" in kinds
        assert [e["kind"] for e in c.get(f"/missions/{mid}/events", params={"after": 1}).json()][0] == "started"
        assert c.get("/drone/state").json()["position"][:2] == [-0.2, 0.1]  # it flew to the drawer
