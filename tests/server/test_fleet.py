"""A server flying several drones: addressing (REST, MCP, the instruction's words), one queue per drone, the
fleet split of the offline agent. The tools are fakes.py's stand-ins, one fake context per drone; the real
simulated fleet flies in tests/e2e/test_fleet_mission.py."""

from __future__ import annotations

import math
import time

import httpx
import pytest
from mcp import Client

from server.agents.addressing import AddressError, parse_address
from server.agents.fleet_split import assign_targets, route_length, share_instruction
from server.app import create_app
from server.fleet import Fleet, UnknownDrone
from server.mcp_server import build_mcp_server
from server.tool_runtime import ToolRuntime
from tests.server.conftest import TOKEN, RunningServer, free_port, make_settings
from tests.server.fakes import FAKE_TOOLS, FakeContext

AUTH = {"Authorization": f"Bearer {TOKEN}"}
IDS = ["drone0", "drone1", "drone2"]


# ---- the instruction's address ---------------------------------------------------------------------------------
@pytest.mark.parametrize("text, drones, rest", [
    ("drone 2, find the blue box", ["drone2"], "find the blue box"),
    ("Drone1: land on the free pad", ["drone1"], "land on the free pad"),
    ("drone0 and drone2, find the box", ["drone0", "drone2"], "find the box"),
    ("both drones, find the blue box and the drawer", IDS, "find the blue box and the drawer"),
    ("find the blue box and the drawer with the fleet", IDS, "find the blue box and the drawer"),
    ("find the blue box", None, "find the blue box"),
    ("go to the drone pad", None, "go to the drone pad"),  # "drone" alone names no drone
])
def test_address_is_read_and_taken_off(text, drones, rest):
    got = parse_address(text, IDS)
    assert got.drones == drones
    assert got.instruction == rest


def test_a_labs_own_ids_address_and_a_with_inside_the_sentence_does_not():
    lab = ["alpha", "cf2"]
    assert parse_address("alpha, find the drawer", lab).drones == ["alpha"]
    got = parse_address("find the drawer with CF2.", lab)
    assert got.drones == ["cf2"] and got.instruction == "find the drawer."
    assert parse_address("alpha and cf2: find the box", lab).drones == ["alpha", "cf2"]
    sticker = parse_address("find the box with the drone 1 sticker", IDS)
    assert sticker.drones is None and sticker.instruction == "find the box with the drone 1 sticker"


def test_unknown_drone_in_the_instruction_is_refused_with_the_known_ones():
    with pytest.raises(AddressError, match="drone7.*drone0, drone1, drone2"):
        parse_address("drone 7, find the box", IDS)


# ---- sharing the targets ------------------------------------------------------------------------------------------
def test_assignment_minimises_the_longest_route():
    drones = {"drone0": (-1.0, 0.0), "drone1": (1.0, 0.0)}
    targets = {"a": (-1.0, 1.0), "b": (-1.0, -1.0), "c": (1.0, 1.0)}
    shares = assign_targets(drones, targets)
    assert shares == {"drone0": ["a", "b"], "drone1": ["c"]}
    longest = max(route_length(drones[d], [targets[t] for t in ts]) for d, ts in shares.items())
    assert math.isclose(longest, 1.0 + 2.0)  # drone0: to a, then b; every other split is longer


def test_one_target_goes_to_the_nearest_drone_and_share_instruction_reads():
    shares = assign_targets({"drone0": (0.0, 0.0), "drone1": (2.0, 0.0)}, {"box": (1.8, 0.1)})
    assert shares == {"drone0": [], "drone1": ["box"]}
    assert share_instruction(["blue box", "drawer"]) == "find the blue box and the drawer"


# ---- the fleet object and MCP -------------------------------------------------------------------------------------
@pytest.fixture
def fleet():
    runtimes = [ToolRuntime(FAKE_TOOLS, FakeContext(position=[x, -1.1, 0.0]), drone_id=d)
                for d, x in (("drone0", -1.0), ("drone1", 1.0))]
    yield Fleet(runtimes)
    for r in runtimes:
        r.close()


def test_fleet_needs_a_name_when_there_are_several(fleet):
    with pytest.raises(UnknownDrone, match="drone0, drone1"):
        fleet.runtime(None)
    with pytest.raises(UnknownDrone, match="unknown drone 'x'"):
        fleet.runtime("x")
    assert fleet.runtime("drone1").drone_id == "drone1"


@pytest.mark.anyio
async def test_mcp_tools_take_a_drone_and_route_to_its_runtime(fleet):
    server = build_mcp_server(fleet)
    async with Client(server) as client:
        tools = (await client.list_tools()).tools
        schema = next(t for t in tools if t.name == "get_drone_state").input_schema
        assert "drone" in schema["properties"] and "drone0, drone1" in schema["properties"]["drone"]["description"]
        one = await client.call_tool("get_drone_state", {"drone": "drone1"})
        assert not one.is_error and one.structured_content["position"][0] == pytest.approx(1.0)
        none = await client.call_tool("get_drone_state", {})
        assert none.is_error and "drone0, drone1" in none.content[0].text
        bad = await client.call_tool("get_drone_state", {"drone": "drone9"})
        assert bad.is_error and "[unknown_drone]" in bad.content[0].text


@pytest.mark.anyio
async def test_one_drone_may_leave_the_address_out():
    rt = ToolRuntime(FAKE_TOOLS, FakeContext(), drone_id="drone0")
    try:
        async with Client(build_mcp_server(rt)) as client:
            assert not (await client.call_tool("get_drone_state", {})).is_error
            assert not (await client.call_tool("get_drone_state", {"drone": "drone0"})).is_error
    finally:
        rt.close()


# ---- REST on a fleet ----------------------------------------------------------------------------------------------
@pytest.fixture
def fleet_client(tmp_path):
    contexts = {"drone0": FakeContext(position=[-1.0, -1.1, 0.0], leg_time_s=0.6),
                "drone1": FakeContext(position=[1.0, -1.1, 0.0], leg_time_s=0.6)}
    app = create_app(make_settings(tmp_path), tools=FAKE_TOOLS, contexts=contexts)
    with RunningServer(app, free_port()) as srv, httpx.Client(base_url=srv.url, headers=AUTH, timeout=30) as c:
        yield c


def _wait(client, mission_id, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = client.get(f"/missions/{mission_id}").json()
        if m["status"] not in ("queued", "running"):
            return m
        time.sleep(0.05)
    raise AssertionError(f"mission {mission_id} stayed {m['status']}")


def test_rest_addresses_drones_and_lists_them(fleet_client):
    c = fleet_client
    assert [d["id"] for d in c.get("/drones").json()] == ["drone0", "drone1"]
    assert c.get("/healthz").json()["drones"] == ["drone0", "drone1"]
    r = c.post("/missions", json={"instruction": "find the blue box", "drone": "drone9"})
    assert r.status_code == 422 and "drone0, drone1" in r.json()["detail"]
    r = c.post("/missions", json={"instruction": "drone 7, find the blue box"})
    assert r.status_code == 422 and "drone7" in r.json()["detail"]
    assert c.get("/missions").json()["total"] == 0  # nothing refused was stored
    assert c.get("/drones/drone9").status_code == 404
    assert c.get("/drone/state", params={"drone": "drone1"}).json()["position"][0] == pytest.approx(1.0)
    assert c.get("/drone/state").status_code == 422  # two drones: which one?


def test_missions_on_two_drones_run_at_the_same_time(fleet_client):
    c = fleet_client
    a = c.post("/missions", json={"instruction": "find the blue box", "drone": "drone0", "agent": "offline"}).json()
    b = c.post("/missions", json={"instruction": "drone 1, find the black box", "agent": "offline"}).json()
    queued = c.post("/missions", json={"instruction": "find the drawer", "drone": "drone0", "agent": "offline"}).json()
    assert (a["drones"], b["drones"], queued["drones"]) == (["drone0"], ["drone1"], ["drone0"])
    # both first missions run together while the third waits in drone0's queue
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        drones = {d["id"]: d for d in c.get("/drones").json()}
        running = {m["id"] for m in c.get("/missions", params={"status": "running"}).json()["missions"]}
        if {a["id"], b["id"]} <= running:
            break
        time.sleep(0.02)
    assert {a["id"], b["id"]} <= running, "the two drones' missions did not overlap"
    assert drones["drone0"]["queue"] == [a["id"], queued["id"]] and drones["drone1"]["queue"] == [b["id"]]
    for m in (a, b, queued):
        done = _wait(c, m["id"])
        assert done["status"] == "succeeded", done.get("error")
    legs = _wait(c, b["id"])["result"]["legs"]
    assert [leg["target"] for leg in legs] == ["black box"]


def test_several_targets_without_a_drone_are_shared_out(fleet_client):
    c = fleet_client
    m = c.post("/missions", json={"instruction": "find the blue box and the black box", "agent": "offline"}).json()
    assert m["drones"] == ["drone0", "drone1"]  # both were free
    done = _wait(c, m["id"])
    assert done["status"] == "succeeded", done.get("error")
    by_drone = {leg["drone"]: leg["target"] for leg in done["result"]["legs"]}
    # the blue box (0.8, 0.6) is nearer drone1 (1.0, -1.1), the black box (-0.9, 0.7) nearer drone0
    assert by_drone == {"drone0": "black box", "drone1": "blue box"}
    assert "drone0:" in done["reply"] and "drone1:" in done["reply"]


@pytest.mark.anyio
async def test_targets_no_view_locates_go_to_the_shortest_routes():
    """Two unlocated targets: neither breaks the assignment (a located point is None), each goes to a drone."""
    from server.agents.base import AgentOutcome
    from server.agents.fleet_split import FleetSplit

    flown = {}

    async def share(text, session):
        flown[session.drone] = text
        return AgentOutcome(agent="offline", instruction=text, success=True, reply="ok")

    class Lead:
        drones = ("drone0", "drone1")

        def on_event(self, kind, data):
            pass

        def for_drone(self, d):
            class One:
                drone = d

                async def call(self, name, args):
                    from server.agents.base import ToolCallResult

                    if name == "get_drone_state":
                        return ToolCallResult(name=name, is_error=False, text="",
                                              structured={"position": [-1.0 if d == "drone0" else 1.0, 0, 0]})
                    if name == "ground":  # nothing is found anywhere
                        return ToolCallResult(name=name, is_error=True, structured=None, text="[target_not_found]")
                    return ToolCallResult(name=name, is_error=False, structured={}, text="")
            return One()

    out = await FleetSplit(share).run("find the blue box, the drawer and the heater", Lead())
    assert out.success and set(flown) <= {"drone0", "drone1"}
    assert sum(t.count("the ") for t in flown.values()) == 3  # every target went to some drone
