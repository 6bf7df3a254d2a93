"""The live Foxglove server (server/foxglove_live.py): a real foxglove-sdk server behind its front, on loopback,
and a real WebSocket client speaking the Foxglove protocol under both of its names; the token beyond loopback; the
--foxglove flag; the shipped layout."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

import numpy as np
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus

from drone_link.drone import Telemetry
from drone_link.wire.messages import Mode
from server.flight_record import FlightRecorder, Layout, current_live
from server.foxglove_live import FoxgloveLive, add_arguments, foxglove_layout, run_with
from server.settings import UnsafeBinding, get_settings
from tests.server.conftest import TOKEN
from tests.server.foxglove_client import FoxgloveClient

SCENE_JSON = json.dumps({"objects": [{"id": "o1", "category": "blue_box", "x": 0.5, "y": -0.5,
                                      "size": [0.3, 0.3, 0.4]}]})


def _state(i: int) -> Telemetry:
    x = np.zeros(13)
    x[0], x[2], x[6] = 0.1 * i, 1.0, 1.0
    return Telemetry(t=0.1 * i, x=x, mode=Mode.HOVER, seq=i + 1, solve_ms=0.5)


def _wait(pred, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def test_a_recorder_streams_its_channels_live_under_both_protocol_names(tmp_path):
    with FoxgloveLive(port=0, drone_ids=("drone7",)) as live:
        assert current_live() is live
        old = FoxgloveClient(live.url, ["/drone7/pose", "/drone7/diagnostics"])  # foxglove.websocket.v1
        new = FoxgloveClient(live.url, ["/drone7/pose"], subprotocol="foxglove.sdk.v1")
        assert _wait(lambda: live.subscribers("/drone7/pose") == 2 and live.subscribers("/drone7/diagnostics") == 1)
        rec = FlightRecorder(tmp_path / "f.mcap", instructions=["x"], agent="offline", drone_id="drone7", live=live)
        for i in range(20):
            rec.drone_state(_state(i))
        rec.close()
        assert _wait(lambda: len(old.messages["/drone7/pose"]) == 20 and len(new.messages["/drone7/pose"]) == 20)
        old.close(), new.close()
    assert current_live() is None
    assert (old.negotiated, new.negotiated) == ("foxglove.websocket.v1", "foxglove.sdk.v1")
    assert [m.pose.position.x for m in old.messages["/drone7/pose"]] == pytest.approx([0.1 * i for i in range(20)])
    assert old.channels["/drone7/odom"]["schemaName"] == "nav_msgs/msg/Odometry"  # advertised before any state
    status = old.messages["/drone7/diagnostics"][-1].status[0]
    assert status.name == "drone7/nmpc" and status.message == "hover"


def test_a_fleet_streams_every_drone_under_its_namespace(tmp_path):
    """A live server for two drones advertises each one's channels (the arena's, and the mission's /events, once);
    one fleet record streams each drone's states on its own namespace."""
    with FoxgloveLive(port=0, drone_ids=("drone0", "drone1")) as live:
        client = FoxgloveClient(live.url, ["/drone0/pose", "/drone1/pose", "/events"])
        assert _wait(lambda: all(live.subscribers(t) for t in ("/drone0/pose", "/drone1/pose", "/events")))
        rec = FlightRecorder(tmp_path / "f.mcap", instructions=["x"], agent="offline", drone_ids=["drone0", "drone1"],
                             live=live)
        for i in range(5):
            rec.drone_state(_state(i), drone_id="drone0")
            rec.drone_state(_state(10 + i), drone_id="drone1")
        rec.event("request_started", {"index": 1})
        rec.close()
        assert _wait(lambda: len(client.messages["/drone1/pose"]) == 5 and client.messages["/events"])
        client.close()
    for drone in ("drone0", "drone1"):
        assert {t for t, _ in Layout(drone).channels().values()} <= set(client.channels)
    assert client.channels["/drone1/odom"]["schemaName"] == "nav_msgs/msg/Odometry"
    assert [m.pose.position.x for m in client.messages["/drone1/pose"]] == pytest.approx([1.0 + 0.1 * i
                                                                                          for i in range(5)])
    assert len(client.messages["/drone0/pose"]) == 5
    assert json.loads(client.messages["/events"][0].data)["kind"] == "request_started"


def test_a_late_client_still_gets_the_arena(tmp_path):
    """Latched channels (arena, planned paths, camera infos) are re-sent to a client that subscribes later."""
    with FoxgloveLive(port=0) as live:
        rec = FlightRecorder(tmp_path / "f.mcap", instructions=["x"], agent="offline", obstacles_json=SCENE_JSON,
                             live=live)
        client = FoxgloveClient(live.url, ["/arena/markers"])
        assert _wait(lambda: client.messages["/arena/markers"])
        client.close()
        rec.close()
    markers = client.messages["/arena/markers"][0].markers
    assert [m.ns for m in markers] == ["arena", "obstacles"] and markers[1].scale.z == pytest.approx(0.4)


def test_beyond_loopback_the_live_server_needs_the_token():
    with pytest.raises(UnsafeBinding, match="AD_API_TOKEN"):
        FoxgloveLive(host="0.0.0.0", port=0)

    async def handshake(url: str, **kw) -> str:
        async with connect(url, subprotocols=["foxglove.websocket.v1"], **kw) as ws:
            return json.loads(await ws.recv())["op"]

    live = FoxgloveLive(host="0.0.0.0", port=0, token=TOKEN)
    try:
        url = f"ws://127.0.0.1:{live.port}"
        for bad in (url, f"{url}/?token=wrong"):
            with pytest.raises(InvalidStatus) as err:
                asyncio.run(handshake(bad))
            assert err.value.response.status_code == 401 and b"token" in err.value.response.body
        assert live.refused == 2  # every refusal counted
        assert asyncio.run(handshake(f"{url}/?token={TOKEN}")) == "serverInfo"
        assert asyncio.run(handshake(url, additional_headers={"Authorization": f"Bearer {TOKEN}"})) == "serverInfo"
    finally:
        live.stop()


def test_the_foxglove_flag(monkeypatch, capsys):
    import argparse

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert parser.parse_args([]).foxglove is None
    assert parser.parse_args(["--foxglove"]).foxglove == 8765
    args = parser.parse_args(["--foxglove", "0", "--foxglove-host", "0.0.0.0"])
    monkeypatch.delenv("AD_API_TOKEN", raising=False)
    get_settings.cache_clear()
    try:
        assert run_with(args, lambda a: 0) == 2  # fails closed, with the reason
        assert "without an API token" in capsys.readouterr().err
        seen = []
        assert run_with(parser.parse_args(["--foxglove", "0"]), lambda a: seen.append(current_live()) or 0) == 0
        assert seen[0] is not None and current_live() is None
        assert run_with(parser.parse_args([]), lambda a: 5) == 5
    finally:
        get_settings.cache_clear()


def test_the_shipped_layout_is_the_recorders_topics():
    shipped = Path(__file__).resolve().parents[2] / "docs" / "foxglove" / "layout.json"
    assert shipped.read_text() == foxglove_layout(), "regenerate docs/foxglove/layout.json (docs/foxglove/README.md)"
    topics = {t for t, _ in Layout().channels().values()}
    text = shipped.read_text()
    named = {t for t in topics if f'"{t}' in text}
    assert {"/arena/markers", "/drone0/pose", "/drone0/path/flown", "/drone0/path/planned", "/top/image/compressed",
            "/drone0/fpv/image/compressed", "/drone0/diagnostics", "/drone0/odom"} <= named
