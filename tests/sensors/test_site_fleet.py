"""A site file that lists several drones (``drones:``): the list form and its refusals, the old form as a list of
one, and ``site_contexts`` building one context per drone over a real router.

The contexts are built from the fixture site's image folders, the site's own NatNet client reading a real UDP
stream (``tests/sensors/natnet_server.py``) of both drones' bodies, and two real onboard nodes (NMPC, simulated
vehicle) that meet the ground only through a zenoh router on loopback, as a lab fleet's drones do.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests.sensors.conftest import LAB_SITE, wait_until
from world.site import LabSite, SiteError, load_site, parse_site

ROOT = Path(__file__).resolve().parents[2]
BASE = LAB_SITE.parent


def _fixture_data() -> dict:
    """The fixture site as a mapping, its paths absolute (so a copy can live anywhere)."""
    data = yaml.safe_load(LAB_SITE.read_text())
    data["top_camera"].update(source=str(BASE / "top"), calibration=str(BASE / "top_view.yaml"))
    data["fpv"].update(rgb=str(BASE / "fpv" / "rgb"), depth=str(BASE / "fpv" / "depth"))
    return data


def _fleet_data(router: str | None = "tcp/127.0.0.1:7447") -> dict:
    """The fixture site with two drones: drone0 on the site-wide FPV folder, drone1 with its own."""
    data = _fixture_data()
    del data["drone"]
    data["mocap"].pop("drone_body")
    own_fpv = {**data["fpv"], "mount": {"offset_m": [0.08, 0.0, -0.02], "pitch_down_deg": 30.0}}
    data["drones"] = [{"id": "drone0", "mocap_body": "drone0"},
                      {"id": "drone1", "mocap_body": "drone1", "fpv": own_fpv}]
    if router is None:
        for i, d in enumerate(data["drones"]):
            d["endpoint"] = f"tcp/127.0.0.1:{7447 + i}"
    else:
        data["router"] = router
    return data


def _parse(data: dict) -> LabSite:
    site = parse_site(data, source="fleet.yaml")
    assert isinstance(site, LabSite)
    return site


# ---- the file ---------------------------------------------------------------------------------------------------
def test_the_list_form_loads():
    site = _parse(_fleet_data())
    entries = site.drone_entries()
    assert [e.id for e in entries] == ["drone0", "drone1"]
    assert [e.mocap_body for e in entries] == ["drone0", "drone1"]
    assert site.router == "tcp/127.0.0.1:7447" and all(e.endpoint is None for e in entries)
    assert entries[0].fpv == site.fpv  # the site-wide camera
    assert entries[1].fpv.mount.pitch_down_deg == 30.0 and entries[1].fpv.rgb == BASE / "fpv" / "rgb"
    assert site.drone_entry("drone1") == entries[1]
    peer = _parse(_fleet_data(router=None))
    assert peer.router is None and [e.endpoint for e in peer.drone_entries()] == ["tcp/127.0.0.1:7447",
                                                                                   "tcp/127.0.0.1:7448"]


def test_the_single_drone_form_is_a_list_of_one():
    site = load_site(LAB_SITE)
    (entry,) = site.drone_entries()
    assert (entry.id, entry.endpoint, entry.certs, entry.mocap_body) == ("drone0", "tcp/127.0.0.1:7447", None,
                                                                         "drone0")
    assert entry.fpv == site.fpv and site.drone_entry() == entry
    data = _fixture_data()
    data["drone"].pop("id")  # the id keeps its default
    assert _parse(data).drone_entry().id == "drone0"
    data["drone"].pop("endpoint")
    data["router"] = "tcp/127.0.0.1:7447"  # one drone may fly through a router too
    assert _parse(data).drone_entry().endpoint is None


def test_the_shipped_fleet_example_loads(tmp_path: Path):
    (tmp_path / "sites").mkdir()
    (tmp_path / "sites" / "fleet_lab.yaml").write_text((ROOT / "sites" / "fleet_lab.yaml").read_text())
    (tmp_path / "calibration").mkdir()
    (tmp_path / "calibration" / "top_view.yaml").write_text((BASE / "top_view.yaml").read_text())
    (tmp_path / "keys").mkdir()
    site = load_site(tmp_path / "sites" / "fleet_lab.yaml")
    assert site.router.startswith("tls/") and [e.id for e in site.drone_entries()] == ["drone0", "drone1"]
    assert all(e.certs == tmp_path / "keys" and e.fpv.kind == "zenoh" for e in site.drone_entries())
    assert site.drone_entries()[1].fpv.mount.pitch_down_deg == 30.0


def _both_forms(d: dict) -> None:
    d["drone"] = {"id": "drone9", "endpoint": "tcp/127.0.0.1:7449"}


@pytest.mark.parametrize("edit, expected", [
    (lambda d: d["drones"][1].update(id="drone0"),
     r"drones.1.id: drone id 'drone0' is drones.0's too; give each drone its own id"),
    (lambda d: d["drones"][1].update(id="drone 1"), r"drones.1.id: String should match pattern"),
    (lambda d: d["drones"][1].update(id="d" * 33), r"drones.1.id: String should match pattern"),
    (lambda d: d["drones"][0].pop("id"), r"drones.0.id: Field required — add it"),
    (_both_forms, r"drones: give `drone:` \(one drone\) or `drones:` \(a fleet\), not both"),
    (lambda d: d.update(drones=[]), r"drones: List should have at least 1 item"),
    (lambda d: d["drones"][1].update(mocap_body="drone0"),
     r"drones.1.mocap_body: rigid body 'drone0' is drones.0's too; give each drone its own rigid body"),
    (lambda d: d["drones"][0].update(mocap_body="blue_box_0"),
     r"drones.0.mocap_body: 'blue_box_0' is a drone's body; remove it from mocap.tracked_objects"),
    (lambda d: d["drones"][0].pop("mocap_body"), r"drones.0.mocap_body: Field required — add it"),
    (lambda d: d["mocap"].update(drone_body="drone0"),
     r"mocap.drone_body: with `drones:` each drone names its own rigid body \(drones.N.mocap_body\)"),
    (lambda d: d["drones"][0].update(endpoint="tcp/127.0.0.1:7450"),
     r"drones.0.endpoint: with `router: tcp/127.0.0.1:7447` the ground reaches every drone through the router"),
    (lambda d: d.pop("router"), (r"drones.0.endpoint: Field required — add where `agentic-diffusion onboard` "
                                 r"listens .*\n  drones.1.endpoint: Field required")),
    (lambda d: d.pop("fpv"), r"drones.0.fpv: Field required — add it, or a site-wide `fpv:` for every drone"),
    (lambda d: d["drones"][1]["fpv"].update(rgb="nowhere"), r"drones.1.fpv.rgb: no folder '.*nowhere'"),
    (lambda d: d["drones"][0].update(certs="no_keys"), r"drones.0.certs: no folder '.*no_keys'"),
    (lambda d: d.update(router="127.0.0.1:7447"), r"router: String should match pattern"),
])
def test_a_bad_fleet_names_the_field(edit, expected):
    data = _fleet_data()
    edit(data)
    with pytest.raises(SiteError, match=expected) as info:
        parse_site(data, base=BASE, source="fleet.yaml")
    assert "docs/site.md" in str(info.value)


def test_one_drone_is_named_where_a_site_has_several():
    site = _parse(_fleet_data())
    with pytest.raises(SiteError, match=r"site 'image-folder test site' has 2 drones \(drone0, drone1\); name one"):
        site.drone_entry()
    with pytest.raises(SiteError, match=r"has no drone 'drone7'; its drones are drone0, drone1"):
        site.drone_entry("drone7")


# ---- the contexts: fast refusals --------------------------------------------------------------------------------
def test_site_context_refuses_a_fleet_and_stand_ins_must_cover_every_drone():
    from tools.site import site_context, site_contexts

    site = _parse(_fleet_data())
    with pytest.raises(SiteError, match=r"has 2 drones \(drone0, drone1\); name one"):
        site_context(site)
    with pytest.raises(ValueError, match=r"drones: give one for each drone of the site \(drone0, drone1\), not for "
                                         r"drone0"):
        site_contexts(site, drones={"drone0": object()})


def test_an_absent_router_or_drone_is_a_clear_error_within_the_timeout():
    """A client session's open waits for its router without end; the site gives up after the timeout and says
    which router. Peer to peer, the first drone that does not answer is named."""
    from drone_link.transport.session import free_tcp_port
    from sensors.base import SensorError
    from tools.site import connect_drones

    routed = _parse(_fleet_data(router=f"tcp/127.0.0.1:{free_tcp_port()}"))
    with pytest.raises(SensorError, match=r"the router tcp/127.0.0.1:\d+ did not answer within 0.5 s \(drone "
                                          r"'drone0'\); is `agentic-diffusion router` running there"):
        connect_drones(routed, timeout_s=0.5)
    data = _fleet_data(router=None)
    for d in data["drones"]:
        d["endpoint"] = f"tcp/127.0.0.1:{free_tcp_port()}"
    with pytest.raises(SensorError, match=r"drone 'drone\d' did not answer on tcp/127.0.0.1:\d+ within"):
        connect_drones(_parse(data), timeout_s=0.5)


# ---- the contexts: two drones through a router --------------------------------------------------------------------
STARTS = {"drone0": (-0.6, -1.0, 0.0), "drone1": (0.6, -1.0, 0.0)}


@pytest.fixture(scope="module")
def fleet():
    """A loopback router, two onboard nodes as its clients, a NatNet stream of both drones' bodies, and the
    fleet site pointing at them: ``(site, nodes)``."""
    from drone_link.simulated.node import build_sim_node
    from drone_link.transport.router import FleetRouter
    from drone_link.transport.session import free_tcp_port
    from sensors.base import RigidBodyPose
    from tests.sensors.test_site_source import MotiveStream
    from world.scene import Scene

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = FleetRouter([ep], None)
    nodes = {d: build_sim_node(Scene(), start, drone_id=d, clock="sim", connect=[ep], mode="client").start()
             for d, start in STARTS.items()}

    def bodies() -> dict[str, RigidBodyPose]:
        return {d: RigidBodyPose(d, n.vehicle.true_state()[:3].copy(), n.vehicle.true_state()[6:10].copy(),
                                 time.monotonic()) for d, n in nodes.items()}

    stream = MotiveStream(bodies, list(STARTS))
    data = _fleet_data(router=ep)
    data["mocap"].update(server="127.0.0.1", local="127.0.0.1", command_port=stream.server.port, multicast=None)
    yield _parse(data), nodes
    stream.close()
    for n in nodes.values():
        n.stop()
    router.close()


def _observe(ctx):
    state = ctx.drone.state()
    return ctx.source.observe(state.x, state.t)


def test_site_contexts_build_one_context_per_drone(fleet):
    from tools.site import site_contexts

    site, _nodes = fleet
    ctxs = site_contexts(site)
    try:
        assert list(ctxs) == ["drone0", "drone1"]
        for drone_id, ctx in ctxs.items():
            assert ctx.real_vehicle is True and ctx.drone.drone_id == drone_id
            assert ctx.source.drone_body == drone_id
        a, b = ctxs["drone0"].source, ctxs["drone1"].source
        assert a.top is b.top and a.poses is b.poses  # one top camera, one NatNet client
        assert a.fpv is not b.fpv and (a.fpv_mount.pitch_down_deg, b.fpv_mount.pitch_down_deg) == (25.0, 30.0)
        for drone_id, ctx in ctxs.items():  # each drone's own link and own rigid body
            assert wait_until(lambda c=ctx: c.drone.state() is not None and _observe(c).mocap is not None, 10.0)
            obs = _observe(ctx)
            assert np.allclose(obs.drone_position[:2], STARTS[drone_id][:2], atol=0.05), (drone_id, obs.drone_position)
            assert np.allclose(ctx.drone.state().x[:2], STARTS[drone_id][:2], atol=0.05)
        ctxs["drone0"].close()  # drone1 keeps its link, the top camera and the motion capture
        time.sleep(site.mocap.stale_timeout_s + 0.1)  # a pose from before the close would be stale by now
        assert _observe(ctxs["drone1"]).mocap is not None and ctxs["drone1"].drone.state() is not None
    finally:
        for ctx in ctxs.values():
            ctx.close()
