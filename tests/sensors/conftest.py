"""Shared fixtures of the sensors tests: the fixture site and a real onboard node for its drone."""

from __future__ import annotations

from pathlib import Path

import pytest

LAB_SITE = Path(__file__).resolve().parent / "data" / "lab_site" / "site.yaml"


@pytest.fixture(scope="module")
def onboard_node():
    """An onboard node (NMPC, simulated vehicle, sim clock) listening on a free loopback port, in the scene the
    fixture site's frames show, at its start; ``(node, endpoint, scene)``."""
    from drone_link.onboard import build_sim_node
    from drone_link.session import free_tcp_port
    from server.world import WorldSpec, load_scene

    scene, start, yaw = load_scene(WorldSpec(scenario="scenario1", seed=0))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    node = build_sim_node(scene, start, listen=[endpoint], clock="sim", start_yaw=yaw).start()
    yield node, endpoint, scene
    node.stop()


def lab_site_at(endpoint: str):
    """The fixture site with its drone at ``endpoint``."""
    from world.site import load_site

    site = load_site(LAB_SITE)
    return site.model_copy(update={"drone": site.drone.model_copy(update={"endpoint": endpoint})})
