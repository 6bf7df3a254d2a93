"""A real site's tool context: its cameras and motion capture (``sensors``) and its drone over the secure link.

A composition root beside ``tools/simulated.py`` (docs/architecture.md): ``site_context(site)`` opens what a
``kind: lab`` site file names and hands the tools the same ``ToolContext`` the simulated arena gives them. The
context is marked ``real_vehicle``: the server runs destructive tools on it only with AD_FLY_REAL_VEHICLE=true.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drone_link.ground.client import DroneClient
from drone_link.transport.security import LinkSecurity
from sensors.base import FrameSource, PoseSource, SensorError
from sensors.calibration import CalibrationError, load_top_view
from sensors.cameras import ImageFolder, open_camera
from sensors.fpv_stream import FpvSubscriber
from sensors.natnet import NatNetConfig, NatNetPoseSource
from sensors.site_source import SiteObservationSource
from sensors.zenoh_pose import ZenohPoseSource
from tools.context import ObstacleMap, ToolConfig, ToolContext
from world.scene import Scene
from world.site import LabSite

DRONE_CONNECT_TIMEOUT_S = 10.0


@dataclass
class SiteSensors:
    """The opened drivers of a site; a test or a replay hands its own in instead of opening the site's."""

    top: FrameSource
    fpv: FrameSource
    poses: PoseSource

    def close(self) -> None:
        for part in (self.top, self.fpv, self.poses):
            part.close()


def site_scene(site: LabSite) -> Scene:
    """The site's arena and surveyed obstacles as a scene (anonymous obstacles only: no targets, no names)."""
    return Scene(kind="site", arena=site.arena, objects=site.obstacle_objects())


def ground_security(site: LabSite, link_certs: Path | None = None) -> LinkSecurity | None:
    """The ground identity of the site's ``drone.certs`` folder (a `keys init` folder), else of ``link_certs``
    (what `serve --link-certs` / AD_LINK_CERTS name); None: no certificates, so loopback only."""
    folder = site.drone.certs or link_certs
    if folder is None:
        return None
    security = LinkSecurity.from_dir(folder, "ground", [site.drone.id])
    security.check()
    return security


def connect_drone(site: LabSite, *, link_certs: Path | None = None,
                  timeout_s: float = DRONE_CONNECT_TIMEOUT_S) -> DroneClient:
    """The ground client of the site's drone; fails closed (``drone_link.transport.security.check_endpoints``) and fails
    loudly when the onboard node does not answer."""
    client = DroneClient(site.drone.id, connect=[site.drone.endpoint], security=ground_security(site, link_certs))
    if not client.wait_connected(timeout_s):
        client.close()
        raise SensorError(f"drone {site.drone.id!r} did not answer on {site.drone.endpoint} within {timeout_s:g} s; "
                          "is `agentic-diffusion onboard` running there with the same --drone-id and certificates?")
    return client


def open_sensors(site: LabSite, drone: DroneClient) -> SiteSensors:
    """Open the site's top camera, FPV source and motion capture. The FPV and pose streams over zenoh share the
    drone's link session (its TLS and access control)."""
    opened: list[Any] = []
    try:
        for opener in (open_top_camera, open_fpv, open_mocap):
            opened.append(opener(site, drone))
        return SiteSensors(*opened)
    except Exception:
        for part in opened:
            part.close()
        raise


def open_top_camera(site: LabSite, drone: DroneClient | None = None) -> FrameSource:
    cam = site.top_camera
    return open_camera(cam.source, timeout_s=cam.timeout_s, size=(cam.width, cam.height), loop=cam.loop)


def open_fpv(site: LabSite, drone: DroneClient | None = None) -> FrameSource:
    f = site.fpv
    if f.kind == "folder":
        return ImageFolder(f.rgb, loop=f.loop, depth_dir=f.depth, depth_scale_m=f.depth_scale_m,
                           size=(f.intrinsics.width, f.intrinsics.height))
    return FpvSubscriber(drone.session, site.drone.id)


def open_mocap(site: LabSite, drone: DroneClient | None = None) -> PoseSource:
    m = site.mocap
    if m.kind == "natnet":
        return NatNetPoseSource(NatNetConfig(server_address=m.server, command_port=m.command_port,
                                             data_port=m.data_port, multicast_group=m.multicast,
                                             local_address=m.local))
    if drone.guard.security is not None:
        # the link's access control admits pose puts only ground -> onboard, so over mutual TLS nothing could
        # reach a ground-side subscriber: refuse instead of waiting for poses that never come
        raise SensorError("mocap.kind zenoh: over the secure link poses flow only from the ground to the drone; "
                          "on the ground read motion capture directly (mocap.kind natnet) and let "
                          "`agentic-diffusion mocap bridge` forward it to the drone")
    return ZenohPoseSource(drone.session, site.drone.id, bodies=[m.drone_body, *m.tracked_objects],
                           max_age_s=m.stale_timeout_s)


def site_context(site: LabSite, *, config: ToolConfig | None = None, detector: Any = None,
                 planner_loader: Callable[[str], Any] | None = None, sensors: SiteSensors | None = None,
                 drone: Any = None, link_certs: Path | None = None) -> ToolContext:
    """The tools' context on a real site. ``sensors`` / ``drone`` replace what the site file names (tests; a
    recorded flight); otherwise the drone is connected (with ``drone.certs``, else ``link_certs``) and the sensors
    opened here, and closed with the context."""
    try:
        calibration = load_top_view(site.top_camera.calibration)
    except CalibrationError as exc:
        raise SensorError(f"top_camera.calibration: {exc}") from None
    cam = site.top_camera
    if (calibration.intrinsics.width, calibration.intrinsics.height) != (cam.width, cam.height):
        raise SensorError(f"top_camera: the calibration is for {calibration.intrinsics.width}x"
                          f"{calibration.intrinsics.height} px, the site file says {cam.width}x{cam.height}; "
                          "recalibrate at the camera's resolution or fix width/height")
    own_drone = drone is None
    drone = connect_drone(site, link_certs=link_certs) if own_drone else drone
    try:
        own_sensors = sensors is None
        sensors = open_sensors(site, drone) if own_sensors else sensors
    except Exception:
        if own_drone:
            drone.close()
        raise
    source = SiteObservationSource(top=sensors.top, top_calibration=calibration, fpv=sensors.fpv,
                                   fpv_intrinsics=site.fpv.intrinsics, fpv_mount=site.fpv.mount,
                                   poses=sensors.poses, drone_body=site.mocap.drone_body,
                                   objects=site.mocap.tracked_objects, stale_timeout_s=site.mocap.stale_timeout_s)
    config = (config or ToolConfig()).model_copy(update={"geofence_margin_m": site.geofence.margin_m})

    def close() -> None:
        if own_sensors:
            sensors.close()
        if own_drone:
            drone.close()

    scene = site_scene(site)
    ctx = ToolContext(source=source, drone=drone, arena=site.arena, obstacle_map=ObstacleMap.from_scene(scene),
                      config=config, detector=detector, planner_loader=planner_loader, on_close=close, scene=scene)
    ctx.real_vehicle = True  # the server's gate: destructive tools need AD_FLY_REAL_VEHICLE=true
    return ctx
