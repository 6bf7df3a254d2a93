"""The hostile-input reproductions of issue #23 over REST, and the settings that now mean what they say.

Each test is one reproduction from the issue: it failed (a 500, a file read, a wrong number) before the
validation layer (world.validation) and passes after it.
"""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from bench.fuzz import HOSTILE_REQUESTS
from server.app import create_app
from server.settings import Settings
from server.store import MissionStore
from tests.server.conftest import TOKEN, make_settings
from tests.server.fakes import FAKE_TOOLS, FakeContext

AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture
def client(tmp_path):
    app = create_app(make_settings(tmp_path), tools=FAKE_TOOLS, context=FakeContext())
    with TestClient(app, headers=AUTH) as c:
        yield c


@pytest.fixture
def scenario_client(tmp_path):
    """A server that loads worlds (so scenario names are resolved), with a folder of extra scenarios."""
    folder = tmp_path / "scenarios"
    folder.mkdir()
    (folder / "lab.yaml").write_text((_builtin("scenario2")).read_text())
    app = create_app(make_settings(tmp_path, scenario_dir=folder), tools=FAKE_TOOLS,
                     context_factory=lambda spec: FakeContext())
    with TestClient(app, headers=AUTH) as c:
        yield c


def _builtin(name: str):
    from sim.scenario import SCENARIO_DIR

    return SCENARIO_DIR / f"{name}.yaml"


def _no_value_echoed(body: dict) -> None:
    for err in body["detail"] if isinstance(body["detail"], list) else []:
        assert set(err) == {"loc", "msg", "type"}  # never the rejected input


# ---- scenario paths ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("scenario", ["/etc/ld.so.conf", "../../../etc/hosts", "scenario1.yaml", "a/b"])
def test_a_scenario_is_a_name_never_a_path(scenario_client, scenario):
    r = scenario_client.post("/missions", json={"instruction": "x", "scenario": scenario})
    assert r.status_code == 422
    assert "include" not in r.text and "localhost" not in r.text  # /etc/ld.so.conf's and /etc/hosts' content
    _no_value_echoed(r.json())


def test_a_secret_yaml_file_is_never_read_or_echoed(scenario_client, tmp_path):
    secret = tmp_path / "secrets.yaml"
    secret.write_text("api_key: SECRET-0123456789\n")
    for ref in (str(secret), str(secret.with_suffix("")), "secrets"):
        r = scenario_client.post("/missions", json={"instruction": "x", "scenario": ref})
        assert r.status_code == 422 and "SECRET" not in r.text, r.text


def test_scenarios_by_name_builtin_and_from_the_configured_folder(scenario_client):
    r = scenario_client.post("/missions", json={"instruction": "x", "scenario": "nope"})
    assert r.status_code == 422 and "lab" in r.text and "scenario1" in r.text  # says what is known
    for name in ("scenario2", "lab"):
        r = scenario_client.post("/missions", json={"instruction": "find the drawer", "agent": "offline",
                                                    "scenario": name})
        assert r.status_code == 202, r.text


def test_scenario_file_errors_say_where_not_what(tmp_path):
    from sim.scenario import ScenarioError, load_scenario

    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\ntitle: t\npassword: hunter2\ndrone_start: {x: oops, y: 0}\nobjects: []\n"
                   "requests: []\n")
    with pytest.raises(ScenarioError) as err:
        load_scenario(bad)
    assert "hunter2" not in str(err.value) and "oops" not in str(err.value)
    assert "drone_start.x" in str(err.value)
    bad.write_text("name: [unclosed secret-token")
    with pytest.raises(ScenarioError, match="line 1") as err:
        load_scenario(bad)
    assert "secret-token" not in str(err.value)


# ---- the nine 500s -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("method, path, kwargs", HOSTILE_REQUESTS,
                         ids=[f"{m} {p} {sorted(k.values())!r:.40}" for m, p, k in HOSTILE_REQUESTS])
def test_hostile_requests_are_refused_with_a_body_that_renders(client, method, path, kwargs):
    if path.endswith("/stream") and "hz" not in kwargs.get("params", {}):
        pytest.skip("an SSE route: checked by test_huge_positions_are_422")
    r = client.request(method, path, **kwargs)
    assert r.status_code in (404, 422), (r.status_code, r.text)
    body = r.json()  # renders: no NaN, no lone surrogate
    _no_value_echoed(body)


@pytest.mark.parametrize("path", ["/missions?offset=9223372036854775808", "/missions/m-x/events?after=2e30",
                                  "/missions/m-x/events/stream?after=18446744073709551616"])
def test_huge_positions_are_422(client, path):
    assert client.get(path).status_code == 422


def test_nan_seed_is_a_422_that_renders(client):
    r = client.post("/missions", content=b'{"instruction": "x", "seed": NaN}',
                    headers={"content-type": "application/json"})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "seed"]


def test_control_characters_are_refused_not_stored(client):
    for text in ("find \x1b[31mthe box", "find the \u202exob", "find\x00", "bad \ud800"):
        r = client.post("/missions", content=json.dumps({"instruction": text}),  # ASCII escapes, as a client may
                        headers={"content-type": "application/json"})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "instruction"], r.text
        assert "\x1b" not in r.text and "\u202e" not in r.text
    r = client.post("/chat", json={"message": "hi\x1b]0;pwned\x07"})
    assert r.status_code == 422
    assert client.get("/missions").json()["total"] == 0
    ok = client.post("/missions", json={"instruction": "find the drawer\nthen the blue box", "agent": "offline"})
    assert ok.status_code == 202  # newlines are text


def test_unknown_fields_refused(client):
    r = client.post("/missions", json={"instruction": "x", "geofence": {"zmax": 99}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "geofence"]


# ---- settings and totals -----------------------------------------------------------------------------------
def test_list_total_honours_the_status_filter(client):
    store: MissionStore = client.app.state.store
    for status in ("succeeded", "failed", "failed"):
        rec, _ = store.create_mission(instruction="x", agent="offline", drone_id="drone0", request={})
        store.update_mission(rec.id, status=status)
    assert client.get("/missions").json()["total"] == 3
    failed = client.get("/missions", params={"status": "failed"}).json()
    assert failed["total"] == 2 and len(failed["missions"]) == 2
    assert client.get("/missions", params={"status": "x"}).status_code == 422


def test_data_dir_places_storage(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("AD_DATA_DIR", str(tmp_path / "data"))
    s = Settings()
    assert s.db_path == tmp_path / "data" / "missions.sqlite3"
    assert s.artifacts_dir == tmp_path / "data" / "artifacts"
    monkeypatch.setenv("AD_DB_PATH", "other.sqlite3")  # relative: under the data dir, not the working dir
    assert Settings().db_path == tmp_path / "data" / "other.sqlite3"
    monkeypatch.delenv("AD_DATA_DIR")
    monkeypatch.delenv("AD_DB_PATH")
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert Settings().db_path == tmp_path / "xdg" / "agentic-diffusion" / "missions.sqlite3"


def test_one_drone_id_on_the_link_and_over_rest():
    import inspect

    from drone_link.ground.client import DroneClient
    from drone_link.simulated.drones import start_sim_drone
    from drone_link.simulated.node import build_sim_node

    default = Settings().drone_id
    for func in (DroneClient.__init__, start_sim_drone, build_sim_node):
        assert inspect.signature(func).parameters["drone_id"].default == default == "drone0"
