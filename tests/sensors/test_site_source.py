"""A real site's observation source and tool context, from the fixture site whose cameras are image folders.

Motion capture is a small in-test ``PoseSource`` for the unit tests, and for the flight the site's own NatNet client
reading a real UDP stream (``tests/sensors/natnet_server.py``, packets built from the SDK's layout) of the vehicle's
and the objects' poses; the drone is a real onboard node (NMPC, simulated vehicle) reached over a real zenoh TCP
link, as a site's drone is.
"""

from __future__ import annotations

import math
import threading
import time

import cv2
import numpy as np
import pytest

from sensors.base import RigidBodyPose, SensorError
from sensors.calibration import IntrinsicCalibration, TopViewCalibration, load_top_view
from sensors.cameras import ImageFolder
from sensors.site_source import SiteObservationSource
from tests.sensors.conftest import LAB_SITE, lab_site_at
from world.site import PinholeIntrinsics, load_site

FIXTURE = LAB_SITE


class FakePoses:
    """Motion capture whose bodies a test sets (``bodies``) or reads from a function (``live``)."""

    def __init__(self, live=None) -> None:
        self.bodies: dict[str, RigidBodyPose] = {}
        self.live = live
        self.closed = False

    def latest(self) -> dict[str, RigidBodyPose]:
        return {**self.bodies, **(self.live() if self.live else {})}

    def close(self) -> None:
        self.closed = True


def _body(name: str, xyz, yaw: float = 0.0, *, age_s: float = 0.0, tracked: bool = True) -> RigidBodyPose:
    return RigidBodyPose(name, np.asarray(xyz, float), np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]),
                         time.monotonic() - age_s, tracked)


def _state(xyz=(0.0, 0.0, 0.0)) -> np.ndarray:
    """A 13-state at rest, level, at ``xyz``: what the link reports."""
    x = np.zeros(13)
    x[:3], x[6] = xyz, 1.0
    return x


def _source(site, poses, calibration=None) -> SiteObservationSource:
    return SiteObservationSource(
        top=ImageFolder(site.top_camera.source.path), top_calibration=calibration or load_top_view(
            site.top_camera.calibration),
        fpv=ImageFolder(site.fpv.rgb, depth_dir=site.fpv.depth), fpv_intrinsics=site.fpv.intrinsics,
        fpv_mount=site.fpv.mount, poses=poses, drone_body="drone0", objects=site.mocap.tracked_objects,
        stale_timeout_s=0.5)


def test_observation_from_folders_and_mocap():
    site = load_site(FIXTURE)
    poses = FakePoses()
    poses.bodies = {"drone0": _body("drone0", (0.5, -0.3, 1.0), math.pi / 2),
                    "blue_box_0": _body("blue_box_0", (0.3, 0.2, 0.2), 0.4),
                    "black_box_0": _body("black_box_0", (0.0, 0.0, 0.2), age_s=2.0),   # stale
                    "drawer_0": _body("drawer_0", (0.0, 0.0, 0.2), tracked=False),     # lost this frame
                    "someone_elses": _body("someone_elses", (0.0, 0.0, 0.0))}          # not in the site file
    src = _source(site, poses)
    obs = src.observe(_state(), t=12.0)
    top_file = cv2.imread(str(site.top_camera.source.path / "0000.png"))[..., ::-1]
    assert np.array_equal(obs.top_rgb, top_file)  # no distortion in this calibration: undistortion is the identity
    assert obs.fpv_rgb.shape == (85, 128, 3) and obs.fpv_depth.dtype == np.float32
    assert 0.3 < float(np.median(obs.fpv_depth[obs.fpv_depth > 0])) < 5.0  # millimetres became metres
    # the FPV camera sits on the mocap body: yaw 90 deg, 6 cm ahead of it, looking 25 deg down
    assert np.allclose(obs.fpv_camera.t_wc, (0.5, -0.3 + 0.06, 1.0), atol=1e-9)
    assert np.allclose(obs.fpv_camera.R_wc[:, 2], (0.0, math.cos(math.radians(25)), -math.sin(math.radians(25))))
    assert obs.drone_yaw == pytest.approx(math.pi / 2) and obs.mocap is not None
    assert [(o.id, o.category) for o in src.tracked_objects(12.0)] == [("blue_box_0", "blue_box")]
    assert src.tracked_objects(12.0)[0].yaw == pytest.approx(0.4)

    poses.bodies["drone0"] = _body("drone0", (0.5, -0.3, 1.0), age_s=1.0)  # stale: the link's estimate is used
    obs = src.observe(_state((-0.2, 0.4, 0.8)), t=13.0)
    assert obs.mocap is None and np.allclose(obs.drone_position, (-0.2, 0.4, 0.8))
    src.close()
    assert poses.closed


def test_top_frames_are_undistorted_with_the_calibration():
    site = load_site(FIXTURE)
    flat = load_top_view(site.top_camera.calibration)
    dist = np.array([-0.2, 0.05, 0.0, 0.0, 0.0])
    i = flat.intrinsics
    bent = TopViewCalibration(IntrinsicCalibration(i.K, dist, i.width, i.height, 0.0), flat.R_wc, flat.t_wc,
                              flat.H_px_to_floor, 0.0, ())
    obs = _source(site, FakePoses(), bent).observe(_state(), 0.0)
    raw = cv2.imread(str(site.top_camera.source.path / "0000.png"))[..., ::-1]
    expected = cv2.undistort(raw, i.K, dist)
    assert np.abs(obs.top_rgb.astype(int) - expected.astype(int)).mean() < 2.0
    assert np.abs(obs.top_rgb.astype(int) - raw.astype(int)).mean() > 5.0


def test_frames_of_the_wrong_size_are_refused():
    site = load_site(FIXTURE)
    src = _source(site, FakePoses())
    src.fpv_intrinsics = PinholeIntrinsics(width=640, height=480, fx=600, fy=600, cx=320, cy=240)
    with pytest.raises(SensorError, match=r"FPV frame is 128x85 px, the site file's fpv.intrinsics are for 640x480"):
        src.observe(_state(), 0.0)


# ---- the whole site context: tools on folders + mocap + a real link to an onboard node -------------------------
def mocap_of(node, scene):
    """Motion capture of the onboard node's vehicle and the scene's tracked objects (poses as Motive would send)."""
    def latest() -> dict[str, RigidBodyPose]:
        x = node.vehicle.true_state()
        bodies = {"drone0": RigidBodyPose("drone0", x[:3].copy(), x[6:10].copy(), time.monotonic())}
        for o in scene.objects:
            if o.tracked:
                bodies[o.id] = _body(o.id, (o.x, o.y, o.z0 + o.height / 2), o.yaw)
        return bodies
    return latest


class MotiveStream:
    """A NatNet server on loopback streaming ``live()``'s poses at 100 Hz, in Motive's Y-up axes."""

    def __init__(self, live, names: list[str]) -> None:
        from tests.sensors.natnet_server import Body, FakeMotive

        self.live = live
        self.server = FakeMotive([Body(i + 1, name, (0.0, 0.0, 0.0)) for i, name in enumerate(names)])
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._stream, daemon=True)
        self._thread.start()

    def _stream(self) -> None:
        number = 0
        while not self._stop.wait(0.01):
            poses = self.live()
            for body in self.server.bodies:
                p, q = poses[body.name].position, poses[body.name].quaternion  # ENU, (w, x, y, z)
                body.position = (p[0], p[2], -p[1])  # the inverse of sensors.natnet.motive_to_enu
                body.quat_xyzw = (q[1], q[3], -q[2], q[0])
            number += 1
            self.server.send_frame(number)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.server.close()


@pytest.fixture(scope="module")
def site_flight(detector_weights, onboard_node):
    """The site context on the fixture site: image-folder cameras, the site's NatNet client on a real stream."""
    from tools.site import SiteSensors, open_fpv, open_mocap, open_top_camera, site_context

    node, endpoint, scene = onboard_node
    site = lab_site_at(endpoint)
    stream = MotiveStream(mocap_of(node, scene), [site.mocap.drone_body, *site.mocap.tracked_objects])
    site = site.model_copy(update={"mocap": site.mocap.model_copy(update={
        "server": "127.0.0.1", "command_port": stream.server.port, "multicast": None, "local": "127.0.0.1"})})
    ctx = site_context(site, detector=detector_weights, sensors=SiteSensors(
        top=open_top_camera(site), fpv=open_fpv(site), poses=open_mocap(site, None)))
    yield ctx, node
    ctx.close()
    stream.close()


@pytest.fixture(scope="module")
def detector_weights():
    from tools.detection.offline import DEFAULT_WEIGHTS, OfflineDetector

    if not DEFAULT_WEIGHTS.exists():
        pytest.skip(f"offline detector weights missing at {DEFAULT_WEIGHTS}")
    return OfflineDetector.load()


def test_site_context_observes_grounds_and_flies(site_flight):
    from tools.execute import execute_mission
    from tools.mission import plan_mission
    from tools.observe import observe
    from tools.schemas import ExecuteMissionInput, LegRequest, ObserveInput, PlanMissionInput

    ctx, node = site_flight
    assert ctx.real_vehicle is True  # the server's AD_FLY_REAL_VEHICLE gate applies
    out = observe(ctx, ObserveInput())
    assert [v.view for v in out.views] == ["top", "fpv"]
    assert {o.id for o in out.tracked_objects} == {"blue_box_0", "black_box_0", "fire_extinguisher_0", "drawer_0"}
    plan = plan_mission(ctx, PlanMissionInput(targets=[LegRequest(target="blue box", view="top")]))
    assert plan.accepted, plan.refusal
    res = execute_mission(ctx, ExecuteMissionInput(plan_id=plan.plan_id, leg_timeout_s=60.0))
    leg = res.legs[0]
    assert res.success and leg.status == "reached", (leg.status, leg.cause)
    goal = np.asarray(plan.legs[0].goal_world[:2])
    assert np.linalg.norm(node.vehicle.true_state()[:2] - goal) <= 0.3
