"""A simulated fleet served as a lab would run it: ``serve --drones 2`` on a real uvicorn, each onboard node its own
``agentic-diffusion onboard --sim`` process behind the ground's loopback zenoh router, the real tools, detector and
diffusion planners. One REST mission names no drone and two targets: it is split between the drones, both fly,
the report says which drone did what, both end landed on their pads, and the flight record holds both."""

from __future__ import annotations

import math
import time

import httpx
from mcap.reader import make_reader

from server.app import create_app
from server.flight_record import RECORD_NAME
from server.world import arena_pads
from tests.server.conftest import TOKEN, RunningServer, free_port, make_settings

AUTH = {"Authorization": f"Bearer {TOKEN}"}


def test_rest_fleet_mission_is_split_flown_and_recorded(tmp_path):
    app = create_app(make_settings(tmp_path, drones=2, seed=2))
    with RunningServer(app, free_port()) as srv, httpx.Client(base_url=srv.url, headers=AUTH, timeout=60) as c:
        drones = c.get("/drones").json()
        assert [d["id"] for d in drones] == ["drone0", "drone1"] and all(d["online"] for d in drones)
        m = c.post("/missions", json={"instruction": "find the blue box and the black box", "agent": "offline"})
        assert m.status_code == 202, m.text
        mid = m.json()["id"]
        assert m.json()["drones"] == ["drone0", "drone1"]
        deadline = time.monotonic() + 300
        while (done := c.get(f"/missions/{mid}").json())["status"] in ("queued", "running"):
            assert time.monotonic() < deadline, "the fleet mission did not end"
            time.sleep(0.5)
        assert done["status"] == "succeeded", done.get("error") or done.get("reply")
        flown = {leg["drone"]: leg["target"] for leg in done["result"]["legs"] if leg["status"] == "reached"}
        assert sorted(flown) == ["drone0", "drone1"] and sorted(flown.values()) == ["black box", "blue box"]
        assert "drone0:" in done["reply"] and "drone1:" in done["reply"]
        after = {d["id"]: d for d in c.get("/drones").json()}
        for pad, (drone_id, d) in zip(arena_pads(2), sorted(after.items())):
            assert d["state"]["mode"] == "landed" and d["queue"] == []
            assert math.dist(d["state"]["position"][:2], pad[:2]) < 0.35, (drone_id, d["state"]["position"])
        record = c.get(f"/missions/{mid}/artifacts/{RECORD_NAME}")
        assert record.status_code == 200
    path = tmp_path / "record.mcap"
    path.write_bytes(record.content)
    with open(path, "rb") as f:
        topics = {ch.topic for ch in make_reader(f).get_summary().channels.values()}
    assert {"/drone0/odom", "/drone1/odom"} <= topics, sorted(topics)
