"""The demo's report writing, settings, and the store on its own."""

from __future__ import annotations

import json

import pytest

from server.demo import run_demo
from server.settings import DEFAULT_MODEL, Settings, check_binding, get_settings, is_loopback
from server.store import IdempotencyConflict, MissionStore
from tests.server.fakes import FAKE_TOOLS, FakeContext


@pytest.mark.anyio
async def test_demo_writes_report_for_a_conversation(tmp_path):
    out = tmp_path / "demo"
    summaries = await run_demo(["find the blue box, fire extinguisher, and the black box.", "find the drawer"],
                               scenario=None, seed=0, out=out, agent_name="offline", context=FakeContext(),
                               tools=FAKE_TOOLS)
    assert [s["success"] for s in summaries] == [True, True]
    assert summaries[0]["legs"][0] == ("fire extinguisher", "fpv", "reached", "drone0")
    for d in ("request_1", "request_2"):
        for name in ("fpv.png", "top.png", "paths.png", "report.md", "events.jsonl"):
            assert (out / d / name).stat().st_size > 0
        assert (out / d / "paths.png").read_bytes()[:4] == b"\x89PNG"
        kinds = [json.loads(line)["kind"] for line in (out / d / "events.jsonl").read_text().splitlines()]
        assert "tool_call" in kinds and "progress" in kinds
    index = (out / "report.md").read_text()
    assert "find the drawer" in index and "request_2/paths.png" in index
    md = (out / "request_1" / "report.md").read_text()
    assert "| 1 | fire extinguisher | fpv | fpv |" in md


def test_settings_from_environment(monkeypatch):
    monkeypatch.setenv("AD_PORT", "8123")
    monkeypatch.setenv("AD_API_TOKEN", "abc")
    monkeypatch.setenv("ANTHROPIC_API_KEY", "sk-x")
    monkeypatch.setenv("AD_FLY_REAL_VEHICLE", "false")
    s = Settings()
    assert s.port == 8123 and s.token() == "abc" and s.claude_enabled()
    assert s.model == DEFAULT_MODEL == "claude-sonnet-4-6"
    assert s.resolve_agent("auto") == "claude" and s.resolve_agent("offline") == "offline"
    assert s.fly_real_vehicle is False
    assert "abc" not in repr(s) and "sk-x" not in repr(s)  # secrets stay secret in logs
    monkeypatch.delenv("ANTHROPIC_API_KEY")
    assert Settings().resolve_agent("auto") == "offline"


def test_get_settings_is_cached_and_not_built_at_import():
    get_settings.cache_clear()
    assert get_settings.cache_info().currsize == 0
    assert get_settings() is get_settings()


@pytest.mark.parametrize("host,loop", [("127.0.0.1", True), ("::1", True), ("localhost", True), ("0.0.0.0", False),
                                       ("192.168.1.5", False), ("drone.lab", False)])
def test_loopback_detection(host, loop):
    assert is_loopback(host) is loop
    if not loop:
        with pytest.raises(ValueError, match="AD_API_TOKEN"):
            check_binding(Settings(host=host))
        check_binding(Settings(host=host, api_token="x" * 20))


def test_store_idempotency_and_interrupted(tmp_path):
    path = tmp_path / "s.db"
    store = MissionStore(path)
    a, created = store.create_mission(instruction="find x", agent="offline", drone_id="d", request={"i": 1},
                                      idempotency_key="k")
    b, created2 = store.create_mission(instruction="find x", agent="offline", drone_id="d", request={"i": 1},
                                       idempotency_key="k")
    assert created and not created2 and a.id == b.id
    with pytest.raises(IdempotencyConflict):
        store.create_mission(instruction="find y", agent="offline", drone_id="d", request={"i": 2}, idempotency_key="k")
    store.update_mission(a.id, status="running")
    store.add_event(a.id, "tool_call", {"name": "observe"})
    store.close()  # a crash: nobody marked it finished
    store, n = MissionStore.open(path)
    assert n == 1
    rec = store.get_mission(a.id)
    assert rec.status == "interrupted" and "stopped" in rec.error
    assert [e.kind for e in store.events(a.id)] == ["tool_call", "interrupted"]
    assert not store.update_mission(a.id, status="succeeded", only_if_active=True)  # final states stay final
    assert store.get_mission(a.id).status == "interrupted"
    store.close()


def test_demo_cli_unknown_scenario_is_a_clear_error(tmp_path, capsys):
    from server.cli import main

    assert main(["demo", "--scenario", "scenario99", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert "scenario99" in err and "scenario1" in err
