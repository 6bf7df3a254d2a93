"""A real site's tool contexts: its cameras and motion capture (``sensors``) and its drones over the secure link.

A composition root beside ``tools/simulated.py`` (docs/architecture.md): ``site_contexts(site)`` opens what a
``kind: lab`` site file names and hands the tools, per drone, the same ``ToolContext`` the simulated arena gives
them; ``site_context(site)`` is the one context of a single-drone site. A fleet's drones share the top camera and
the motion capture; each has its own link, FPV camera and rigid body. Every context is marked ``real_vehicle``:
the server runs destructive tools on it only with AD_FLY_REAL_VEHICLE=true.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drone_link.ground.client import DroneClient
from drone_link.transport.security import LinkSecurity
from drone_link.transport.session import router_client
from drone_link.wire.messages import Mode
from sensors.base import FrameSource, PoseSource, SensorError
from sensors.calibration import CalibrationError, TopViewCalibration, load_top_view
from sensors.cameras import ImageFolder, open_camera
from sensors.fpv_stream import FpvSubscriber
from sensors.natnet import NatNetConfig, NatNetPoseSource
from sensors.site_source import SiteObservationSource
from sensors.zenoh_pose import ZenohPoseSource
from tools.context import ObstacleMap, ToolConfig, ToolContext
from world.scene import Scene
from world.site import DroneEntry, LabSite

DRONE_CONNECT_TIMEOUT_S = 10.0


@dataclass
class SiteSensors:
    """The drivers one drone's tools read (in a fleet the top camera and a NatNet client are the same objects for
    every drone); a test or a replay hands its own in instead of opening the site's."""

    top: FrameSource
    fpv: FrameSource
    poses: PoseSource

    def close(self) -> None:
        for part in (self.top, self.fpv, self.poses):
            part.close()


def site_scene(site: LabSite) -> Scene:
    """The site's arena and surveyed obstacles as a scene (anonymous obstacles only: no targets, no names)."""
    return Scene(kind="site", arena=site.arena, objects=site.obstacle_objects())


def ground_security(site: LabSite, link_certs: Path | None = None, *,
                    drone_id: str | None = None) -> LinkSecurity | None:
    """The ground identity of the drone's ``certs`` folder (a `keys init` folder), else of ``link_certs`` (what
    `serve --link-certs` / AD_LINK_CERTS name); None: no certificates, so loopback only. ``drone_id``: which drone
    of the site (None: its only one)."""
    entry = site.drone_entry(drone_id)
    folder = entry.certs or link_certs
    if folder is None:
        return None
    security = LinkSecurity.from_dir(folder, "ground", [entry.id])
    security.check()
    return security


def _open_client(site: LabSite, entry: DroneEntry, link_certs: Path | None, timeout_s: float) -> DroneClient:
    """The drone's ground client, not yet answered: peer to peer to its endpoint, or a zenoh client of the site's
    router. One session per drone, so closing one drone's context leaves the others' links up."""
    security = ground_security(site, link_certs, drone_id=entry.id)
    if site.router is None:
        return DroneClient(entry.id, connect=[entry.endpoint], security=security)
    return _through_router(site, entry, security, timeout_s)


def _through_router(site: LabSite, entry: DroneEntry, security: LinkSecurity | None,
                    timeout_s: float) -> DroneClient:
    """A zenoh client session's open blocks until its router answers, and without end when none does (the link
    retries its peers forever), so it opens on a thread of its own and is given up after ``timeout_s``; a client
    that opens later is closed at once."""
    done: dict[str, Any] = {}
    lock, gave_up = threading.Lock(), threading.Event()

    def run() -> None:
        try:
            client = DroneClient(entry.id, **router_client(site.router, security, listen=[], connect=[]))
        except Exception as exc:  # noqa: BLE001 - handed to the caller
            done["error"] = exc
            return
        with lock:
            if gave_up.is_set():
                client.close()
            done["client"] = client

    thread = threading.Thread(target=run, name=f"router-client-{entry.id}", daemon=True)
    thread.start()
    thread.join(timeout_s)
    with lock:
        if "error" in done:
            raise done["error"]
        if "client" in done:
            return done["client"]
        gave_up.set()
    raise SensorError(f"the router {site.router} did not answer within {timeout_s:g} s (drone {entry.id!r}); is "
                      f"`agentic-diffusion router` running there with {entry.id} in its --drones?")


def _answered(site: LabSite, client: DroneClient, deadline: float, timeout_s: float) -> DroneClient:
    """``client`` once its onboard node answers (before ``deadline``, ``time.monotonic()``); else it is closed and
    the error says where it looked."""
    if client.wait_connected(max(0.0, deadline - time.monotonic())):
        return client
    client.close()
    entry = site.drone_entry(client.drone_id)
    if site.router is None:
        where, runs = f"on {entry.endpoint}", "`agentic-diffusion onboard`"
    else:
        where, runs = f"through the router {site.router}", f"`agentic-diffusion onboard --router {site.router}`"
    raise SensorError(f"drone {entry.id!r} did not answer {where} within {timeout_s:g} s; is {runs} running there "
                      "with the same --drone-id and certificates?")


def connect_drone(site: LabSite, drone_id: str | None = None, *, link_certs: Path | None = None,
                  timeout_s: float = DRONE_CONNECT_TIMEOUT_S) -> DroneClient:
    """The ground client of the site's drone ``drone_id`` (None: its only one); fails closed
    (``drone_link.transport.security.check_endpoints``) and fails loudly when the onboard node does not answer."""
    client = _open_client(site, site.drone_entry(drone_id), link_certs, timeout_s)
    return _answered(site, client, time.monotonic() + timeout_s, timeout_s)


def connect_drones(site: LabSite, *, link_certs: Path | None = None,
                   timeout_s: float = DRONE_CONNECT_TIMEOUT_S) -> dict[str, DroneClient]:
    """Every drone of the site, by id: all links opened first, then every drone waited for within the same
    ``timeout_s`` (a fleet does not wait N times as long); nothing stays open when one fails."""
    opened: dict[str, DroneClient] = {}
    answered: dict[str, DroneClient] = {}
    try:
        for entry in site.drone_entries():
            opened[entry.id] = _open_client(site, entry, link_certs, timeout_s)
        deadline = time.monotonic() + timeout_s
        while opened:
            drone_id, client = opened.popitem()
            answered[drone_id] = _answered(site, client, deadline, timeout_s)  # closes it on failure
        return {e.id: answered[e.id] for e in site.drone_entries()}
    except Exception:
        for client in (*opened.values(), *answered.values()):
            client.close()
        raise


@dataclass
class FleetSensors:
    """The drivers of a site's drones: ``per_drone`` what each drone's tools read, ``shared`` the ones every drone
    reads (the top camera; a NatNet client), ``own`` each drone's own ones (its FPV camera; a zenoh pose
    subscriber on its link), closed with that drone's context."""

    per_drone: dict[str, SiteSensors]
    shared: list[Any] = field(default_factory=list)
    own: dict[str, list[Any]] = field(default_factory=dict)

    def close(self) -> None:
        for parts in self.own.values():
            for part in parts:
                part.close()
        for part in self.shared:
            part.close()


def open_fleet_sensors(site: LabSite, drones: dict[str, Any]) -> FleetSensors:
    """Open the site's top camera and motion capture once and each drone's FPV camera. Sharing is safe: the
    drivers serve concurrent readers (``OpenCVCapture`` hands out its newest frame under a lock, ``ImageFolder``
    advances under a lock, so drones take turns through one recording as they would share one camera;
    ``NatNetPoseSource.latest()`` copies under a lock) and each drone's ``SiteObservationSource`` only reads
    them. Zenoh streams (FPV, zenoh poses) are per drone: they come on that drone's keys over its link session."""
    fleet = FleetSensors(per_drone={})
    try:
        top = open_top_camera(site)
        fleet.shared.append(top)
        poses = open_mocap(site, None) if site.mocap.kind == "natnet" else None
        if poses is not None:
            fleet.shared.append(poses)
        for entry in site.drone_entries():
            own = fleet.own.setdefault(entry.id, [])
            own.append(open_fpv(site, drones[entry.id], drone_id=entry.id))
            if poses is None:
                own.append(open_mocap(site, drones[entry.id], drone_id=entry.id))
            fleet.per_drone[entry.id] = SiteSensors(top=top, fpv=own[0], poses=poses or own[1])
        return fleet
    except Exception:
        fleet.close()
        raise


def open_top_camera(site: LabSite, drone: DroneClient | None = None) -> FrameSource:
    cam = site.top_camera
    return open_camera(cam.source, timeout_s=cam.timeout_s, size=(cam.width, cam.height), loop=cam.loop)


def open_fpv(site: LabSite, drone: DroneClient | None = None, *, drone_id: str | None = None) -> FrameSource:
    """The FPV camera of the drone ``drone_id`` (None: the site's only one); a zenoh stream over ``drone``'s link."""
    entry = site.drone_entry(drone_id)
    f = entry.fpv
    if f.kind == "folder":
        return ImageFolder(f.rgb, loop=f.loop, depth_dir=f.depth, depth_scale_m=f.depth_scale_m,
                           size=(f.intrinsics.width, f.intrinsics.height))
    return FpvSubscriber(drone.session, entry.id)


def open_mocap(site: LabSite, drone: DroneClient | None = None, *, drone_id: str | None = None) -> PoseSource:
    """Motion capture: a NatNet client (every body; one serves every drone), or the zenoh poses on the keys of the
    drone ``drone_id`` (None: the site's only one) over ``drone``'s link."""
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
    entry = site.drone_entry(drone_id)
    return ZenohPoseSource(drone.session, entry.id, bodies=[entry.mocap_body, *m.tracked_objects],
                           max_age_s=m.stale_timeout_s)


def _top_calibration(site: LabSite) -> TopViewCalibration:
    try:
        calibration = load_top_view(site.top_camera.calibration)
    except CalibrationError as exc:
        raise SensorError(f"top_camera.calibration: {exc}") from None
    cam = site.top_camera
    if (calibration.intrinsics.width, calibration.intrinsics.height) != (cam.width, cam.height):
        raise SensorError(f"top_camera: the calibration is for {calibration.intrinsics.width}x"
                          f"{calibration.intrinsics.height} px, the site file says {cam.width}x{cam.height}; "
                          "recalibrate at the camera's resolution or fix width/height")
    return calibration


class _LastCloses:
    """What every drone of a site reads (the top camera, a NatNet client): closed when the last drone's context
    closes, so closing one drone's context leaves the others seeing."""

    def __init__(self, parts: list[Any], users: int) -> None:
        self._parts, self._users, self._lock = list(parts), users, threading.Lock()

    def release(self) -> None:
        with self._lock:
            self._users -= 1
            last = self._users == 0
        if last:
            for part in self._parts:
                part.close()


def _given(what: str, given: dict[str, Any] | None, ids: list[str]) -> None:
    if given is not None and sorted(given) != sorted(ids):
        raise ValueError(f"{what}: give one for each drone of the site ({', '.join(ids)}), not for "
                         f"{', '.join(given) or 'none'}")


def site_contexts(site: LabSite, *, config: ToolConfig | None = None, detector: Any = None,
                  planner_loader: Callable[[str], Any] | None = None, sensors: dict[str, SiteSensors] | None = None,
                  drones: dict[str, Any] | None = None, link_certs: Path | None = None) -> dict[str, ToolContext]:
    """The tools' context of each drone of a real site, by id in the file's order (one for a ``drone:`` site).

    ``sensors`` / ``drones`` (one per drone id) replace what the site file names (tests; a recorded flight) and
    stay the caller's to close. Otherwise the drones are connected (each with its ``certs``, else ``link_certs``;
    through the site's ``router`` when it has one) and the sensors opened here: the top camera and a NatNet
    client once, closed with the last context; a drone's link and FPV camera with its own context. The detector
    and planner loader given are shared by every drone."""
    calibration = _top_calibration(site)
    ids = [e.id for e in site.drone_entries()]
    _given("sensors", sensors, ids)
    _given("drones", drones, ids)
    links = dict(drones) if drones is not None else connect_drones(site, link_certs=link_certs)
    own_links = drones is None
    try:
        fleet = FleetSensors(per_drone=dict(sensors)) if sensors is not None else open_fleet_sensors(site, links)
    except Exception:
        for link in links.values() if own_links else ():
            link.close()
        raise
    shared = _LastCloses(fleet.shared, users=len(ids))
    config = (config or ToolConfig()).model_copy(update={"geofence_margin_m": site.geofence.margin_m})

    def closer(drone_id: str) -> Callable[[], None]:
        def close() -> None:  # a drone's zenoh streams before its link's session, the shared parts last
            for part in fleet.own.get(drone_id, ()):
                part.close()
            if own_links:
                links[drone_id].close()
            shared.release()
        return close

    return {e.id: _drone_context(site, e, links[e.id], fleet.per_drone[e.id], calibration, config, detector,
                                 planner_loader, closer(e.id)) for e in site.drone_entries()}


def _drone_context(site: LabSite, entry: DroneEntry, drone: Any, sensors: SiteSensors,
                   calibration: TopViewCalibration, config: ToolConfig, detector: Any,
                   planner_loader: Callable[[str], Any] | None, on_close: Callable[[], None]) -> ToolContext:
    """One drone's context: its own observation source (its rigid body, its FPV camera) on the site's sensors."""
    m = site.mocap
    source = SiteObservationSource(top=sensors.top, top_calibration=calibration, fpv=sensors.fpv,
                                   fpv_intrinsics=entry.fpv.intrinsics, fpv_mount=entry.fpv.mount,
                                   poses=sensors.poses, drone_body=entry.mocap_body, objects=m.tracked_objects,
                                   stale_timeout_s=m.stale_timeout_s)
    scene = site_scene(site)
    ctx = ToolContext(source=source, drone=drone, arena=site.arena, obstacle_map=ObstacleMap.from_scene(scene),
                      config=config, detector=detector, planner_loader=planner_loader, on_close=on_close,
                      scene=scene)
    ctx.real_vehicle = True  # the server's gate: destructive tools need AD_FLY_REAL_VEHICLE=true
    st = drone.state()
    if st is not None and st.mode is Mode.LANDED:  # where it stood when the server connected is its pad
        ctx.home = (float(st.p[0]), float(st.p[1]), 0.0)
    return ctx


def site_context(site: LabSite, *, config: ToolConfig | None = None, detector: Any = None,
                 planner_loader: Callable[[str], Any] | None = None, sensors: SiteSensors | None = None,
                 drone: Any = None, link_certs: Path | None = None) -> ToolContext:
    """The tools' context of a site's only drone (``site_contexts`` for a fleet; a SiteError names the drones of a
    site with several). ``sensors`` / ``drone`` replace what the site file names (tests; a recorded flight);
    otherwise the drone is connected (with its ``certs``, else ``link_certs``) and the sensors opened here, and
    closed with the context."""
    only = site.drone_entry().id
    return site_contexts(site, config=config, detector=detector, planner_loader=planner_loader,
                         sensors=None if sensors is None else {only: sensors},
                         drones=None if drone is None else {only: drone}, link_certs=link_certs)[only]
