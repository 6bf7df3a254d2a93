"""The site file: the shipped examples load, relative paths resolve, bad files name the field and what to try."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from server.world import WorldSpec, world_spec
from world.site import LabSite, SimSite, SiteError, load_site

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = ROOT / "tests" / "sensors" / "data" / "lab_site" / "site.yaml"


def _variant(tmp_path: Path, edit) -> Path:
    """A copy of the fixture site (its paths made absolute) changed by ``edit(data)``."""
    data = yaml.safe_load(FIXTURE.read_text())
    base = FIXTURE.parent
    data["top_camera"]["source"] = str(base / "top")
    data["top_camera"]["calibration"] = str(base / "top_view.yaml")
    data["fpv"]["rgb"], data["fpv"]["depth"] = str(base / "fpv" / "rgb"), str(base / "fpv" / "depth")
    edit(data)
    path = tmp_path / "site.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_fixture_site_resolves_relative_paths():
    site = load_site(FIXTURE)
    assert isinstance(site, LabSite)
    assert site.top_camera.source.kind == "folder"
    assert site.top_camera.source.path == FIXTURE.parent / "top"
    assert site.top_camera.calibration == FIXTURE.parent / "top_view.yaml"
    assert site.fpv.kind == "folder" and site.fpv.depth == FIXTURE.parent / "fpv" / "depth"
    assert site.mocap.tracked_objects["blue_box_0"] == "blue_box"
    assert len(site.obstacle_objects()) == 6 and all(o.category == "obstacle" for o in site.obstacle_objects())


def test_shipped_paper_site_and_sim_site_load(tmp_path: Path):
    # the example points at a calibration and a keys folder a lab makes itself: give it stand-ins beside it
    (tmp_path / "sites").mkdir()
    (tmp_path / "sites" / "paper_lab.yaml").write_text((ROOT / "sites" / "paper_lab.yaml").read_text())
    (tmp_path / "calibration").mkdir()
    (tmp_path / "calibration" / "top_view.yaml").write_text((FIXTURE.parent / "top_view.yaml").read_text())
    (tmp_path / "keys").mkdir()
    paper = load_site(tmp_path / "sites" / "paper_lab.yaml")
    assert paper.drone.certs == tmp_path / "keys"
    assert isinstance(paper, LabSite)
    assert paper.mocap.kind == "natnet" and paper.drone.endpoint.startswith("tls/")
    assert paper.top_camera.source.kind == "device" and paper.top_camera.source.device == 0
    sim = load_site(ROOT / "sites" / "sim.yaml")
    assert isinstance(sim, SimSite)


def test_sim_site_is_exactly_the_default_world():
    assert world_spec() == WorldSpec()
    sim = load_site(ROOT / "sites" / "sim.yaml")
    assert world_spec(site=ROOT / "sites" / "sim.yaml") == WorldSpec(scenario=sim.scenario, seed=sim.seed)
    assert world_spec(site=FIXTURE) == WorldSpec(site=FIXTURE)


@pytest.mark.parametrize("edit, expected", [
    (lambda d: d.pop("arena"), r"arena: Field required — add it"),
    (lambda d: d["top_camera"].update(sorce=0), r"top_camera.sorce: Extra inputs are not permitted — not a field "
                                                r"here: check its spelling or remove it"),
    (lambda d: d["top_camera"].update(source="no/such/folder"), r"top_camera.source: '.*no/such/folder' is neither "
                                                                r"a folder of images nor a video file, and not a URL"),
    (lambda d: d["top_camera"].update(source=-1), r"top_camera.source: a device index is >= 0"),
    (lambda d: d["top_camera"].update(calibration="missing.yaml"),
     r"top_camera.calibration: no calibration file '.*missing.yaml'; make it with `agentic-diffusion calibrate "
     r"top-view"),
    (lambda d: d["top_camera"].update(width=0), r"top_camera.width: Input should be greater than 0"),
    (lambda d: d["fpv"].update(kind="usb"), r"fpv: Input tag 'usb' found using 'kind' does not match any of the "
                                            r"expected tags: 'zenoh', 'folder' — use one of the kinds listed"),
    (lambda d: d["fpv"].update(rgb="nowhere"), r"fpv.rgb: no folder '.*nowhere'"),
    (lambda d: d["mocap"]["tracked_objects"].update(chair_7="spaceship"),
     r"mocap.tracked_objects: rigid body 'chair_7': unknown category 'spaceship'; use a catalogue key"),
    (lambda d: d["mocap"]["tracked_objects"].update(drone0="blue_box"),
     r"mocap: 'drone0' is the drone's body; remove it from tracked_objects"),
    (lambda d: d["mocap"].update(data_port=70000), r"mocap.data_port: Input should be less than or equal to 65535"),
    (lambda d: d["drone"].update(id="drone 0"), r"drone.id: String should match pattern"),
    (lambda d: d["drone"].update(certs="no_keys"), r"drone.certs: no folder '.*no_keys'"),
    (lambda d: d.pop("drone"), r"drone: Field required — add it \(or `drones:`, one entry per drone, for a fleet\)"),
    (lambda d: d["drone"].pop("endpoint"), r"drone.endpoint: Field required — add where `agentic-diffusion onboard`"),
    (lambda d: d.update(router="tcp/127.0.0.1:7447"),
     r"drone.endpoint: with `router: tcp/127.0.0.1:7447` the ground reaches every drone through the router only"),
    (lambda d: d["mocap"].pop("drone_body"), r"mocap.drone_body: Field required — add the drone's rigid-body name"),
    (lambda d: d.pop("fpv"), r"fpv: Field required — add it"),
    (lambda d: d["arena"].update(xmax=-2.0), r"arena: need xmin < xmax, ymin < ymax and ceiling > 0"),
    (lambda d: d["geofence"].update(margin_m=2.0), r"geofence: the margins leave no room inside the arena"),
    (lambda d: d["obstacles"][0].update(size=[0.2, 0.0, 1.0]), r"obstacles.0.size: every size must be > 0 m"),
    (lambda d: d.update(kind="mars"), r"\(top level\): Input tag 'mars' found using 'kind'"),
])
def test_bad_site_names_the_field(tmp_path: Path, edit, expected):
    with pytest.raises(SiteError, match=expected) as info:
        load_site(_variant(tmp_path, edit))
    assert "docs/site.md" in str(info.value)


def test_sim_site_takes_no_sensors(tmp_path: Path):
    path = tmp_path / "sim.yaml"
    path.write_text("kind: sim\nseed: 3\ntop_camera: {source: 0}\n")
    with pytest.raises(SiteError, match=r"top_camera: Extra inputs are not permitted"):
        load_site(path)


def test_unreadable_site_files(tmp_path: Path):
    with pytest.raises(SiteError, match=r"no site file .*; write one"):
        load_site(tmp_path / "absent.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("kind: lab\narena: {xmin: -1\n  top_camera: [\n")
    with pytest.raises(SiteError, match=r"line \d+, column \d+ is not valid YAML"):
        load_site(bad)
    listed = tmp_path / "list.yaml"
    listed.write_text("- kind: sim\n")
    with pytest.raises(SiteError, match=r"a site file is a mapping"):
        load_site(listed)
