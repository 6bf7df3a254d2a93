"""``serve --site``: the server builds its tool context from a site file; a sim site is exactly the default.

The lab-site server runs the fixture site (image-folder cameras) against a real onboard node over zenoh; only its
motion-capture driver is replaced by an in-test source (the NatNet client is tested on its own against a real
UDP stream).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from fastapi.testclient import TestClient

from server.app import create_app
from server.cli import main as cli
from server.settings import Settings
from server.world import WorldSpec
from tests.sensors.conftest import LAB_SITE
from tests.sensors.test_site_source import FakePoses, mocap_of

ROOT = Path(__file__).resolve().parents[2]


def _site_file(tmp_path: Path, endpoint: str) -> Path:
    """The fixture site with absolute paths and its drone at ``endpoint``."""
    data = yaml.safe_load(LAB_SITE.read_text())
    base = LAB_SITE.parent
    data["top_camera"].update(source=str(base / "top"), calibration=str(base / "top_view.yaml"))
    data["fpv"].update(rgb=str(base / "fpv" / "rgb"), depth=str(base / "fpv" / "depth"))
    data["drone"]["endpoint"] = endpoint
    path = tmp_path / "site.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_serve_a_lab_site(tmp_path: Path, onboard_node, monkeypatch):
    import tools.site

    node, endpoint, scene = onboard_node
    monkeypatch.setattr(tools.site, "open_mocap", lambda site, drone: FakePoses(live=mocap_of(node, scene)))
    settings = Settings(site=_site_file(tmp_path, endpoint), data_dir=tmp_path / "data")
    with TestClient(create_app(settings)) as client:
        runtime = client.app.state.fleet.lead
        assert runtime.context.real_vehicle is True
        png = client.get("/observations/top.png")
        assert png.status_code == 200, png.text
        served = cv2.imdecode(np.frombuffer(png.content, np.uint8), cv2.IMREAD_COLOR)
        assert np.array_equal(served, cv2.imread(str(LAB_SITE.parent / "top" / "0000.png")))
        assert client.get("/healthz").json()["world"] == {"scenario": None, "seed": 0, "site": "site.yaml"}
        state = client.get("/drone/state").json()
        assert abs(state["position"][1] - (-1.096)) < 0.05, state
        refused = client.post("/missions", json={"instruction": "find the blue box", "scenario": "scenario2"})
        assert refused.status_code == 422
        assert "this server flies the site site.yaml; scenario and seed choose a simulated arena" in refused.text


def test_serve_refuses_a_bad_site_before_starting(tmp_path: Path, capsys):
    bad = tmp_path / "site.yaml"
    bad.write_text("kind: lab\nname: x\n")
    assert cli(["serve", "--site", str(bad), "--db", str(tmp_path / "m.db")]) == 2
    err = capsys.readouterr().out
    assert "arena: Field required — add it" in err and "top_camera: Field required" in err


def test_a_sim_site_is_the_embedded_default(tmp_path: Path):
    seen: list[WorldSpec] = []

    def factory(spec: WorldSpec):
        seen.append(spec)
        from tests.server.fakes import FakeContext

        return FakeContext()

    for site in (None, ROOT / "sites" / "sim.yaml"):
        settings = Settings(site=site, scenario="scenario1", data_dir=tmp_path / "data")
        with TestClient(create_app(settings, context_factory=factory)):
            pass
    assert seen == [WorldSpec(scenario="scenario1", seed=0), WorldSpec(scenario="scenario1", seed=0)]


def test_demo_with_a_lab_site_needs_an_instruction(tmp_path: Path, capsys):
    assert cli(["demo", "--site", str(LAB_SITE), "--out", str(tmp_path)]) == 2
    assert "with a kind: lab site give the instruction to fly" in capsys.readouterr().err


def test_silent_drone_is_a_clear_error(tmp_path: Path):
    """No onboard node on the endpoint: the context is not built, and the error says where it looked."""
    from drone_link.transport.session import free_tcp_port
    from sensors.base import SensorError
    from tools.site import connect_drone
    from world.site import load_site

    site = load_site(_site_file(tmp_path, f"tcp/127.0.0.1:{free_tcp_port()}"))
    with pytest.raises(SensorError, match=r"drone 'drone0' did not answer on tcp/127.0.0.1:\d+ within 0.5 s; is "
                                          r"`agentic-diffusion onboard` running there"):
        connect_drone(site, timeout_s=0.5)


def test_the_link_to_a_site_drone_fails_closed(tmp_path: Path):
    """Beyond loopback the site's drone needs its certificates and a tls/ endpoint (drone_link.transport.security)."""
    from drone_link.transport.certs import init_keys
    from drone_link.transport.security import InsecureLinkError
    from tools.site import connect_drone
    from world.site import load_site

    site = load_site(_site_file(tmp_path, "tcp/192.168.1.20:7447"))
    with pytest.raises(InsecureLinkError, match=r"refusing to connect to 'tcp/192.168.1.20:7447' without "
                                                r"certificates.*keys init"):
        connect_drone(site, timeout_s=0.5)
    init_keys(tmp_path / "keys", ["drone0"])
    with_keys = site.model_copy(update={"drone": site.drone.model_copy(update={"certs": tmp_path / "keys"})})
    with pytest.raises(InsecureLinkError, match=r"with certificates the link runs over TLS only; write it as "
                                                r"'tls/192.168.1.20:7447'"):
        connect_drone(with_keys, timeout_s=0.5)
    with pytest.raises(InsecureLinkError, match=r"TLS only"):  # serve --link-certs / AD_LINK_CERTS when it has none
        connect_drone(site, link_certs=tmp_path / "keys", timeout_s=0.5)
