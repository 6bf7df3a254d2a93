"""Flight records: one MCAP file per mission, in ROS 2 message schemas, so Foxglove, rosbags, ``ros2 bag`` or any
ROS 2 tool opens it and ``agentic-diffusion replay`` can re-run the ground side from it. The same channels stream
live over the Foxglove WebSocket protocol when a live server runs (``server/foxglove_live.py``).

Hooked in at one place: :meth:`FlightRecorder.attach` wraps a ``ToolContext``'s observation source and drone, so
every observation the tools take and every drone state they see is written, and the tool runtime hands it every
tool call and result (:meth:`ToolRuntime.recording <server.tool_runtime.ToolRuntime.recording>`). REST missions
and ``demo`` both run through that.

Every schema is a ROS 2 package resource name (``pkg/msg/Type``) with its ``.msg`` text and dependencies
(``server/ros2_msgdefs.py``); messages are CDR. A drone's channels live under its namespace (``/drone0/...``, from
the drone id), so several drones share one Foxglove view or one bag; the arena's own channels stay at the root.
A fleet mission writes one record (``recorder_for`` of the fleet's contexts, :meth:`FlightRecorder.attach` of
each): every drone's channels under its own namespace, the arena's (markers, obstacles, top camera, tracked
objects, ``/tf``) at the root, shared (the top camera's image as each drone's observation took it), the
mission's own events (no drone's) on ``/events``; each drone's tool results, flights and commands on its
``{ns}/events``, naming it.
Log time: wall clock; header stamps: the drone link's node time, the clock the tools see. Topics, ``{ns}`` the drone's
namespace::

    /top/image/compressed      sensor_msgs/msg/CompressedImage  PNG, one per observation
    /top/camera_info           sensor_msgs/msg/CameraInfo       K, no distortion (frames are rectified)
    /tf                        tf2_msgs/msg/TFMessage           world -> {ns}/base_link at each state; world ->
                                                                top_camera, {ns}/fpv_camera at each observation
                                                                (optical frames: x right, y down, z forward)
    /arena/markers             visualization_msgs/msg/MarkerArray  the arena box, the surveyed obstacles, the geofence
    /tracked_objects           vision_msgs/msg/Detection3DArray the tracked objects (class_id = category, id = object id)
    /tracked_objects/markers   visualization_msgs/msg/MarkerArray  the same, as labelled spheres
    /tracked/<id>              geometry_msgs/msg/PoseStamped    each tracked object whenever the tools read them
    {ns}/fpv/image/compressed  sensor_msgs/msg/CompressedImage  PNG
    {ns}/fpv/depth             sensor_msgs/msg/Image            32FC1, metres along the optical axis (0 = no reading)
    {ns}/fpv/camera_info       sensor_msgs/msg/CameraInfo
    {ns}/pose                  geometry_msgs/msg/PoseStamped    every drone state the tools saw
    {ns}/odom                  nav_msgs/msg/Odometry            the same states: pose, and the twist in the body
                                                                frame ({ns}/base_link, REP 105)
    {ns}/diagnostics           diagnostic_msgs/msg/DiagnosticArray  per state: mode, NMPC solve time, flags, seq, leg,
                                                                progress, escapes (exact values; replay reads them)
    {ns}/reference             geometry_msgs/msg/PointStamped   the point of the leg the NMPC tracks (the leg's point
                                                                at the state's progress), while tracking
    {ns}/reference/path        nav_msgs/msg/Path                the leg being flown, when its flight starts
    {ns}/path/flown            nav_msgs/msg/Path                the mission's flown path so far (5 cm spacing)
    {ns}/path/planned          nav_msgs/msg/Path                each leg as execute_mission planned it (one message
                                                                per leg: what replay compares)
    {ns}/path/preview          nav_msgs/msg/Path                plan_trajectory previews
    {ns}/detections            vision_msgs/msg/Detection2DArray ``ground`` / ``rank_candidates`` boxes (frame_id =
                                                                the view's camera frame)
    {ns}/observation/pose      geometry_msgs/msg/PoseStamped    the drone pose an observation's frames were taken
                                                                at; it ends that observation's messages
    {ns}/mocap/pose            geometry_msgs/msg/PoseStamped    the observation's motion-capture sample (stamp: its
                                                                capture time), when there is one
    {ns}/state_reads           std_msgs/msg/UInt64              the seq of each state a tool read (``state()`` on a
                                                                tool worker thread), in order: what replay hands back
    {ns}/events                std_msgs/msg/String              JSON: tool calls and results, the mission's events
                                                                (no ROS type fits them); ``drone_id``: whose
    /events                    std_msgs/msg/String              a fleet record's mission-wide events (the same JSON)

Metadata ``mission``: instructions (JSON), agent, scenario, seed, ``drone_ids`` (JSON list: the record's drones,
the lead first), ``drone_id`` (a one-drone record's only), the tools' configuration (JSON), the onboard geofence
(JSON) when the node told it (a fleet record writes it when it closes, once every drone it holds is known);
attachment ``surveyed_obstacles.json``: the arena and its obstacles without labels (what
``tools.context.ObstacleMap`` holds), so replay plans around the same obstacles.
"""

from __future__ import annotations

import json
import logging
import math
import re
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

# the CDR encoder mcap_ros2's own Writer uses; taken directly so one encoding serves the file and the live stream
from mcap_ros2._dynamic import serialize_dynamic
from pydantic import BaseModel
from scipy.spatial.transform import Rotation

from server.ros2_msgdefs import MSGDEFS
from server.tool_runtime import TOOL_THREAD_PREFIX

log = logging.getLogger(__name__)

WORLD_FRAME = "world"
TOP_CAMERA_FRAME = "top_camera"
DEFAULT_DRONE_ID = "drone0"
RECORD_NAME = "flight.mcap"  # a mission's record, beside its other artefacts
OBSTACLES_ATTACHMENT = "surveyed_obstacles.json"
MISSION_METADATA = "mission"
RECORD_LAYOUT = "2"  # metadata 'layout': typed ROS 2 channels under the drone's namespace
FLOWN_STEP_M = 0.05  # a flown-path point every 5 cm
FLOWN_PERIOD_S = 0.5  # the flown path is republished at most this often [s of node time]
FLOWN_MAX_POINTS = 4000  # beyond this, every other point is dropped (a long mission's path stays small)
GEOFENCE_QUERY_S = 0.5
TRACKED_MOVE_M = 0.02  # tracked-object markers are rewritten when an object moved this far
MISSION_EVENTS_TOPIC = "/events"  # a fleet record's mission-wide events (a one-drone record: its drone's events)

# the wire's state flag bits (drone_link's StateFlags), for the diagnostics' level
_COLLIDED, _STALLED, _SOLVER_FAIL, _STATE_STALE = 4, 8, 16, 32
_TRACKING_MODES = ("track", "coast")

# role -> (topic, schema); {ns} is the drone's namespace
_LAYOUT: dict[str, tuple[str, str]] = {
    "top_image": ("/top/image/compressed", "sensor_msgs/msg/CompressedImage"),
    "top_info": ("/top/camera_info", "sensor_msgs/msg/CameraInfo"),
    "tf": ("/tf", "tf2_msgs/msg/TFMessage"),
    "arena": ("/arena/markers", "visualization_msgs/msg/MarkerArray"),
    "tracked": ("/tracked_objects", "vision_msgs/msg/Detection3DArray"),
    "tracked_markers": ("/tracked_objects/markers", "visualization_msgs/msg/MarkerArray"),
    "fpv_image": ("{ns}/fpv/image/compressed", "sensor_msgs/msg/CompressedImage"),
    "fpv_depth": ("{ns}/fpv/depth", "sensor_msgs/msg/Image"),
    "fpv_info": ("{ns}/fpv/camera_info", "sensor_msgs/msg/CameraInfo"),
    "pose": ("{ns}/pose", "geometry_msgs/msg/PoseStamped"),
    "odom": ("{ns}/odom", "nav_msgs/msg/Odometry"),
    "diagnostics": ("{ns}/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
    "reference": ("{ns}/reference", "geometry_msgs/msg/PointStamped"),
    "reference_path": ("{ns}/reference/path", "nav_msgs/msg/Path"),
    "flown": ("{ns}/path/flown", "nav_msgs/msg/Path"),
    "planned": ("{ns}/path/planned", "nav_msgs/msg/Path"),
    "preview": ("{ns}/path/preview", "nav_msgs/msg/Path"),
    "detections": ("{ns}/detections", "vision_msgs/msg/Detection2DArray"),
    "observation_pose": ("{ns}/observation/pose", "geometry_msgs/msg/PoseStamped"),
    "mocap_pose": ("{ns}/mocap/pose", "geometry_msgs/msg/PoseStamped"),
    "state_reads": ("{ns}/state_reads", "std_msgs/msg/UInt64"),
    "events": ("{ns}/events", "std_msgs/msg/String"),
}
# the last message of these is re-sent to a live client that subscribes late (what ROS calls transient local)
LATCHED = ("top_info", "arena", "tracked", "tracked_markers", "fpv_info", "reference_path", "flown", "planned",
           "preview")
TRACKED_POSE_SCHEMA = "geometry_msgs/msg/PoseStamped"


def ros_name(name: str) -> str:
    """``name`` as a ROS 2 name token (letters, digits, underscores; not starting with a digit)."""
    token = re.sub(r"[^A-Za-z0-9_]", "_", str(name)) or "_"
    return token if not token[0].isdigit() else f"_{token}"


@dataclass(frozen=True)
class Layout:
    """The topics and frames of one drone's record (and live channels)."""

    drone_id: str = DEFAULT_DRONE_ID

    @property
    def ns(self) -> str:
        return "/" + ros_name(self.drone_id)

    def topic(self, role: str) -> str:
        return _LAYOUT[role][0].format(ns=self.ns)

    def schema(self, role: str) -> str:
        return _LAYOUT[role][1]

    def channels(self) -> dict[str, tuple[str, str]]:
        """role -> (topic, schema) of every fixed channel."""
        return {role: (self.topic(role), schema) for role, (_, schema) in _LAYOUT.items()}

    @property
    def drone_frame(self) -> str:
        return f"{ros_name(self.drone_id)}/base_link"

    @property
    def camera_frames(self) -> dict[str, str]:
        return {"top": TOP_CAMERA_FRAME, "fpv": f"{ros_name(self.drone_id)}/fpv_camera"}


# the topics every record of the default drone has (a record's tracked objects add /tracked/<id>)
TOPICS = tuple(t for t, _ in Layout().channels().values() if t != Layout().topic("mocap_pose"))


class LiveSink(Protocol):
    """Where a recorder sends each encoded message besides the file (``server.foxglove_live.FoxgloveLive``)."""

    def publish(self, topic: str, schema: str, data: bytes, *, log_time: int, latched: bool = False) -> None: ...


_live: LiveSink | None = None  # the process's live server, when one runs: every recorder streams to it


def current_live() -> LiveSink | None:
    return _live


def use_live(sink: LiveSink | None) -> None:
    """Make ``sink`` the process's live server (None: none)."""
    global _live
    _live = sink


# ---- message builders ------------------------------------------------------------------------------------------

def stamp(t: float) -> dict[str, int]:
    """builtin_interfaces/Time of ``t`` seconds (node time may be negative before the node started: clamp)."""
    ns = max(0, round(float(t) * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def header(t: float, frame_id: str) -> dict:
    return {"stamp": stamp(t), "frame_id": frame_id}


def pose_msg(position, quaternion_wxyz) -> dict:
    w, x, y, z = (float(v) for v in quaternion_wxyz)
    px, py, pz = (float(v) for v in position)
    return {"position": {"x": px, "y": py, "z": pz}, "orientation": {"x": x, "y": y, "z": z, "w": w}}


def _vec(v) -> dict:
    x, y, z = (float(c) for c in v)
    return {"x": x, "y": y, "z": z}


def quaternion_of(rotation: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix."""
    x, y, z, w = Rotation.from_matrix(np.asarray(rotation, float)).as_quat()
    return np.array([w, x, y, z])


def camera_info_msg(camera: Any, t: float, frame_id: str) -> dict:
    k = [camera.fx, 0.0, camera.cx, 0.0, camera.fy, camera.cy, 0.0, 0.0, 1.0]
    p = [camera.fx, 0.0, camera.cx, 0.0, 0.0, camera.fy, camera.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return {"header": header(t, frame_id), "height": int(camera.height), "width": int(camera.width),
            "distortion_model": "plumb_bob", "d": [0.0] * 5, "k": [float(v) for v in k],
            "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], "p": [float(v) for v in p], "binning_x": 0,
            "binning_y": 0, "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}


def _transform(t: float, parent: str, child: str, translation, quaternion_wxyz) -> dict:
    w, x, y, z = (float(v) for v in quaternion_wxyz)
    return {"header": header(t, parent), "child_frame_id": child,
            "transform": {"translation": _vec(translation), "rotation": {"x": x, "y": y, "z": z, "w": w}}}


def path_msg(t: float, points) -> dict:
    pts = np.asarray(points, float).reshape(-1, 3)
    return {"header": header(t, WORLD_FRAME), "poses": [
        {"header": header(t, WORLD_FRAME), "pose": pose_msg(p, (1.0, 0.0, 0.0, 0.0))} for p in pts]}


def body_velocity(x: np.ndarray) -> list[float]:
    """The world velocity of a 13-state in its body frame: q* v q (q unit, (w, x, y, z))."""
    w, qx, qy, qz = (float(c) for c in x[6:10])
    vx, vy, vz = (float(c) for c in x[3:6])
    # v' = v + 2 r x (r x v + w v) with r = -(qx, qy, qz): rotation by the conjugate
    rx, ry, rz = -qx, -qy, -qz
    cx, cy, cz = ry * vz - rz * vy + w * vx, rz * vx - rx * vz + w * vy, rx * vy - ry * vx + w * vz
    return [vx + 2 * (ry * cz - rz * cy), vy + 2 * (rz * cx - rx * cz), vz + 2 * (rx * cy - ry * cx)]


def odometry_msg(t: float, x: np.ndarray, child_frame: str) -> dict:
    """nav_msgs/Odometry of a 13-state [p, v, q(w,x,y,z), ω]: the twist in the body frame, as REP 105 has it."""
    q = x[6:10]
    v_body = body_velocity(x)
    return {"header": header(t, WORLD_FRAME), "child_frame_id": child_frame,
            "pose": {"pose": pose_msg(x[0:3], q), "covariance": [0.0] * 36},
            "twist": {"twist": {"linear": _vec(v_body), "angular": _vec(x[10:13])}, "covariance": [0.0] * 36}}


def _color(rgb, a: float = 1.0) -> dict:
    r, g, b = (float(c) / 255.0 for c in rgb)
    return {"r": r, "g": g, "b": b, "a": float(a)}


def _marker(frame: str, ns: str, marker_id: int, kind: int, *, pose=None, scale=(1.0, 1.0, 1.0), color=None,
            points=(), text: str = "") -> dict:
    return {"header": header(0.0, frame), "ns": ns, "id": int(marker_id), "type": int(kind), "action": 0,
            "pose": pose or pose_msg((0, 0, 0), (1, 0, 0, 0)), "scale": _vec(scale),
            "color": color or _color((200, 200, 200)), "lifetime": {"sec": 0, "nanosec": 0}, "frame_locked": False,
            "points": [_vec(p) for p in points], "colors": [], "texture_resource": "",
            "texture": {"header": header(0.0, ""), "format": "", "data": b""}, "uv_coordinates": [], "text": text,
            "mesh_resource": "", "mesh_file": {"filename": "", "data": b""}, "mesh_use_embedded_materials": False}


_CUBE, _SPHERE, _CYLINDER, _LINE_LIST, _TEXT = 1, 2, 3, 5, 9


def _box_edges(lo, hi) -> list[tuple[float, float, float]]:
    """LINE_LIST points of the 12 edges of an axis-aligned box."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    c = [(x, y, z) for z in (z0, z1) for (x, y) in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
    edges = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
    return [c[i] for e in edges for i in e]


def arena_markers(scene: Any, geofence: dict | None) -> dict:
    """visualization_msgs/MarkerArray of the arena box, the surveyed obstacles (walls too) and the geofence."""
    a = scene.arena
    markers = [_marker(WORLD_FRAME, "arena", 0, _LINE_LIST, scale=(0.02, 0, 0), color=_color((160, 160, 160)),
                       points=_box_edges((a.xmin, a.ymin, 0.0), (a.xmax, a.ymax, a.ceiling)))]
    obstacles = [w.as_box() for w in getattr(scene, "walls", ())] + [o for o in scene.objects if o.obstacle]
    for i, o in enumerate(obstacles):
        cylinder = str(getattr(o.shape, "value", o.shape)) == "cylinder"
        h = o.yaw / 2
        markers.append(_marker(WORLD_FRAME, "obstacles", i, _CYLINDER if cylinder else _CUBE,
                               pose=pose_msg((o.x, o.y, o.z0 + o.size[2] / 2), (math.cos(h), 0, 0, math.sin(h))),
                               scale=o.size, color=_color(o.color, 0.8)))
    if geofence:
        g = geofence
        markers.append(_marker(WORLD_FRAME, "geofence", 0, _LINE_LIST, scale=(0.015, 0, 0),
                               color=_color((255, 140, 0)),
                               points=_box_edges((g["xmin"], g["ymin"], g["zmin"]), (g["xmax"], g["ymax"], g["zmax"]))))
    return {"markers": markers}


def png_bytes(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(np.asarray(rgb, np.uint8)[..., ::-1]))
    if not ok:  # pragma: no cover - only for malformed arrays
        raise ValueError("could not encode an image as PNG")
    return buf.tobytes()


def state_values(state: Any) -> list[dict[str, str]]:
    """The scalar fields of a ``DroneState`` as diagnostic key/values, floats written with ``repr`` so they read
    back exactly."""
    mode = state.mode
    return [{"key": k, "value": v} for k, v in (
        ("mode", getattr(mode, "label", str(mode))), ("mode_id", str(int(mode))),
        ("solve_ms", repr(float(getattr(state, "solve_ms", 0.0)))), ("t", repr(float(state.t))),
        ("seq", str(int(state.seq))), ("flags", str(int(state.flags))),
        ("leg_id", str(int(getattr(state, "leg_id", 0)))), ("progress", repr(float(getattr(state, "progress", 0.0)))),
        ("escapes", str(int(getattr(state, "escapes", 0)))), ("ref_seq", str(int(getattr(state, "ref_seq", 0)))),
        ("ref_stamp", repr(float(getattr(state, "ref_stamp", 0.0)))))]


def _diagnostic_level(state: Any) -> tuple[int, str]:
    """(DiagnosticStatus level, message) of a state: ERROR when the solver failed or the state is stale, WARN when
    stalled or collided; the message is the mode and what is wrong."""
    flags = int(state.flags)
    level = 2 if flags & (_SOLVER_FAIL | _STATE_STALE) else 1 if flags & (_STALLED | _COLLIDED) else 0
    words = [w for bit, w in ((_SOLVER_FAIL, "solver failed"), (_STATE_STALE, "state stale"),
                              (_STALLED, "stalled"), (_COLLIDED, "collided")) if flags & bit]
    return level, ", ".join([getattr(state.mode, "label", str(state.mode)), *words])


def diagnostics_msg(state: Any, name: str, hardware_id: str) -> dict:
    level, message = _diagnostic_level(state)
    return {"header": header(state.t, ""), "status": [{
        "level": level, "name": name, "message": message, "hardware_id": hardware_id,
        "values": state_values(state)}]}


def _jsonable(value: Any) -> Any:
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    return json.loads(json.dumps(value, default=str))


# ---- CDR of the per-state messages ------------------------------------------------------------------------------
# A state arrives on the link's thread up to 100 times a second and becomes five messages; mcap_ros2's generic
# encoder walks a dict per field (about 0.1 ms a message), these write the same bytes directly (a test compares
# them with mcap_ros2's, type by type).

class _Cdr:
    """Little-endian CDR (the ROS 2 / DDS encapsulation): alignment counts from after the 4-byte header."""

    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray(b"\x00\x01\x00\x00")

    def _align(self, n: int) -> None:
        pad = -(len(self.buf) - 4) % n
        if pad:
            self.buf += bytes(pad)

    def u8(self, v: int) -> None:
        self.buf.append(v)

    def u32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<I", v)

    def string(self, s: str) -> None:
        b = s.encode()
        self.u32(len(b) + 1)
        self.buf += b + b"\x00"

    def header(self, t: float, frame: str) -> None:
        st = stamp(t)
        self._align(4)
        self.buf += struct.pack("<iI", st["sec"], st["nanosec"])
        self.string(frame)

    def f64(self, values) -> None:
        self._align(8)
        self.buf += struct.pack(f"<{len(values)}d", *values)


_ZEROS36 = (0.0,) * 36


def _floats(v) -> list[float]:
    return [float(c) for c in v]


def _xyzw(q_wxyz) -> list[float]:
    w, x, y, z = (float(c) for c in q_wxyz)
    return [x, y, z, w]


def cdr_pose_stamped(t: float, frame: str, p, q_wxyz) -> bytes:
    c = _Cdr()
    c.header(t, frame)
    c.f64(_floats(p) + _xyzw(q_wxyz))
    return bytes(c.buf)


def cdr_point_stamped(t: float, frame: str, p) -> bytes:
    c = _Cdr()
    c.header(t, frame)
    c.f64(_floats(p))
    return bytes(c.buf)


def cdr_odometry(t: float, x: np.ndarray, child_frame: str) -> bytes:
    c = _Cdr()
    c.header(t, WORLD_FRAME)
    c.string(child_frame)
    c.f64(_floats(x[0:3]) + _xyzw(x[6:10]) + list(_ZEROS36) + body_velocity(x) + _floats(x[10:13]) +
          list(_ZEROS36))
    return bytes(c.buf)


def cdr_path(t: float, points) -> bytes:
    """nav_msgs/Path of (N, 3) points, every pose stamped ``t`` in the world frame, unrotated."""
    c = _Cdr()
    c.header(t, WORLD_FRAME)
    pts = np.asarray(points, float).reshape(-1, 3)
    c.u32(len(pts))
    for p in pts.tolist():
        c.header(t, WORLD_FRAME)
        c.f64(p + [0.0, 0.0, 0.0, 1.0])
    return bytes(c.buf)


def cdr_tf(transforms: list[tuple[float, str, str, Any, Any]]) -> bytes:
    """tf2_msgs/TFMessage of (t, parent, child, translation, quaternion (w, x, y, z)) tuples."""
    c = _Cdr()
    c.u32(len(transforms))
    for t, parent, child, translation, q in transforms:
        c.header(t, parent)
        c.string(child)
        c.f64(_floats(translation) + _xyzw(q))
    return bytes(c.buf)


def cdr_diagnostics(state: Any, name: str, hardware_id: str) -> bytes:
    level, message = _diagnostic_level(state)
    c = _Cdr()
    c.header(state.t, "")
    c.u32(1)
    c.u8(level)
    c.string(name)
    c.string(message)
    c.string(hardware_id)
    values = state_values(state)
    c.u32(len(values))
    for kv in values:
        c.string(kv["key"])
        c.string(kv["value"])
    return bytes(c.buf)


class _Leg:
    """The leg being flown: its waypoints and their arc lengths, for the reference point at a progress."""

    def __init__(self, waypoints: np.ndarray) -> None:
        self.points = np.asarray(waypoints, float).reshape(-1, 3)
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        self.s = np.concatenate([[0.0], np.cumsum(seg)])

    def at(self, progress: float) -> np.ndarray:
        s = min(max(float(progress), 0.0), float(self.s[-1]))
        return np.array([np.interp(s, self.s, self.points[:, k]) for k in range(3)])


class DroneRecord:
    """One drone's part of a flight record: its channels (its :class:`Layout`) and what the record keeps of its
    flight (the leg it flies, its flown path, the last state written). :meth:`FlightRecorder.attach` hands it to
    the drone's :class:`RecordingDrone` and :class:`RecordingSource`, so each drone of a fleet writes under its own
    namespace. Each drone's states arrive on its own link thread: each part has its own lock."""

    def __init__(self, recorder: FlightRecorder, drone_id: str) -> None:
        self.recorder = recorder
        self.layout = Layout(drone_id)
        self._state_lock = threading.Lock()  # states arrive from zenoh's thread and the tools' at once
        self._last_state_seq: int | None = None
        self._last_t = 0.0
        self._leg: _Leg | None = None
        self._tracked_seen: tuple[list[str], np.ndarray] = ([], np.zeros((0, 3)))
        self._flown: list[np.ndarray] = []
        self._flown_t: float | None = None
        self._flown_dirty = False
        self.observations = 0

    @property
    def drone_id(self) -> str:
        return self.layout.drone_id

    def _write(self, role: str, message: dict | bytes, *, topic: str | None = None, schema: str | None = None) -> None:
        self.recorder._write(role, message, layout=self.layout, topic=topic, schema=schema)

    def event(self, kind: str, data: Any) -> None:
        """An event of this drone (a flight, a command, a tool result): on its ``{ns}/events``, naming it."""
        self._write("events", {"data": _event_json(kind, data, self.drone_id)})

    def drone_state(self, state: Any, *, tool_read: bool = False) -> None:
        if state is None:
            return
        with self._state_lock:
            if tool_read:
                self._write("state_reads", {"data": int(state.seq)})
            if state.seq == self._last_state_seq:
                return
            self._last_state_seq = state.seq
            self._state(state)

    def _state(self, state: Any) -> None:
        t = self._last_t = float(state.t)
        x = np.asarray(state.x, float)
        lay = self.layout
        self._write("pose", cdr_pose_stamped(t, WORLD_FRAME, x[0:3], x[6:10]))
        # odometry then diagnostics, one after the other: replay puts a state back together from the pair
        self._write("odom", cdr_odometry(t, x, lay.drone_frame))
        self._write("diagnostics", cdr_diagnostics(state, f"{ros_name(lay.drone_id)}/nmpc", lay.drone_id))
        self._write("tf", cdr_tf([(t, WORLD_FRAME, lay.drone_frame, x[0:3], x[6:10])]))
        leg = self._leg
        if leg is not None and getattr(state.mode, "label", "") in _TRACKING_MODES:
            self._write("reference", cdr_point_stamped(t, WORLD_FRAME, leg.at(getattr(state, "progress", 0.0))))
        self._fly_on(t, x[0:3])

    def _fly_on(self, t: float, p: np.ndarray) -> None:
        if not self._flown or np.linalg.norm(p - self._flown[-1]) >= FLOWN_STEP_M:
            self._flown.append(p.copy())
            self._flown_dirty = True
            if len(self._flown) > FLOWN_MAX_POINTS:
                self._flown = self._flown[::2]
        if self._flown_dirty and (self._flown_t is None or t - self._flown_t >= FLOWN_PERIOD_S):
            self._publish_flown(t)

    def _publish_flown(self, t: float) -> None:
        if self._flown:
            self._flown_t, self._flown_dirty = t, False
            self._write("flown", cdr_path(t, self._flown))

    def flight_started(self, waypoints: np.ndarray) -> None:
        """A leg is about to be flown: its path is the reference the NMPC tracks."""
        with self._state_lock:
            self._leg = _Leg(waypoints)
            self._write("reference_path", path_msg(self._last_t, self._leg.points))

    def flight_finished(self) -> None:
        with self._state_lock:
            self._leg = None
            if self._flown_dirty:
                self._publish_flown(self._last_t)

    def observation(self, obs: Any) -> None:
        """Both views, depth, camera infos and the camera poses of one ``world.observation.Observation``: written
        in a row (no other drone's observation in between: replay assembles one from its messages)."""
        messages = self._observation_messages(obs)
        with self.recorder._observation_lock:
            for role, message in messages:
                self._write(role, message)
        self.observations += 1

    def _observation_messages(self, obs: Any) -> list[tuple[str, dict]]:
        """(role, message) of one observation, in the order they are written: its drone pose last."""
        t = float(obs.t)
        frames = self.layout.camera_frames
        depth = np.ascontiguousarray(np.asarray(obs.fpv_depth, "<f4"))
        out: list[tuple[str, dict]] = [
            ("top_image", {"header": header(t, frames["top"]), "format": "png", "data": png_bytes(obs.top_rgb)}),
            ("fpv_image", {"header": header(t, frames["fpv"]), "format": "png", "data": png_bytes(obs.fpv_rgb)}),
            ("fpv_depth", {"header": header(t, frames["fpv"]), "height": depth.shape[0], "width": depth.shape[1],
                           "encoding": "32FC1", "is_bigendian": 0, "step": depth.shape[1] * 4,
                           "data": depth.tobytes()})]
        transforms = []
        for view, cam in (("top", obs.top_camera), ("fpv", obs.fpv_camera)):
            out.append((f"{view}_info", camera_info_msg(cam, t, frames[view])))
            transforms.append(_transform(t, WORLD_FRAME, frames[view], cam.t_wc, quaternion_of(cam.R_wc)))
        out.append(("tf", {"transforms": transforms}))
        mocap = getattr(obs, "mocap", None)
        if mocap is not None:
            out.append(("mocap_pose", {"header": header(mocap.t, WORLD_FRAME),
                                       "pose": pose_msg(mocap.position, mocap.quaternion)}))
        out.append(("observation_pose", {"header": header(t, WORLD_FRAME),
                                         "pose": pose_msg(obs.drone_position, obs.drone_quaternion)}))
        return out

    def tracked_objects(self, t: float, objects: list[Any]) -> None:
        detections, markers = [], []
        for i, o in enumerate(objects):
            oid, category = str(o.id), str(o.category)
            h = float(getattr(o, "yaw", 0.0)) / 2
            pose = pose_msg((o.x, o.y, getattr(o, "z", 0.0)), (math.cos(h), 0.0, 0.0, math.sin(h)))
            self._write("", {"header": header(t, WORLD_FRAME), "pose": pose}, topic=f"/tracked/{ros_name(oid)}",
                        schema=TRACKED_POSE_SCHEMA)
            detections.append({"header": header(t, WORLD_FRAME), "id": oid,
                               "results": [{"hypothesis": {"class_id": category, "score": 1.0},
                                            "pose": {"pose": pose, "covariance": [0.0] * 36}}],
                               "bbox": {"center": pose, "size": _vec((0, 0, 0))}})
            markers.append(_marker(WORLD_FRAME, "tracked", 2 * i, _SPHERE, pose=pose, scale=(0.12, 0.12, 0.12),
                                   color=_color((40, 200, 255), 0.9)))
            above = dict(pose, position=dict(pose["position"], z=pose["position"]["z"] + 0.25))
            markers.append(_marker(WORLD_FRAME, "tracked", 2 * i + 1, _TEXT, pose=above, scale=(0, 0, 0.12),
                                   color=_color((255, 255, 255)), text=oid))
        self._write("tracked", {"header": header(t, WORLD_FRAME), "detections": detections})
        # the tools read them at every state of a flight: markers only when one moved (beyond tracking noise)
        ids = [str(o.id) for o in objects]
        xyz = np.array([[o.x, o.y, getattr(o, "z", 0.0)] for o in objects], float).reshape(-1, 3)
        last_ids, last_xyz = self._tracked_seen
        if ids != last_ids or np.abs(xyz - last_xyz).max(initial=0.0) > TRACKED_MOVE_M:
            self._tracked_seen = (ids, xyz)
            self._write("tracked_markers", {"markers": markers})

    def tool_result(self, name: str, arguments: Any, output: BaseModel | None, error: str | None = None) -> None:
        """A finished tool call of this drone: an event, plus its detections and planned paths on its topics."""
        self.event("tool_result", _tool_result_data(name, arguments, output, error))
        if output is None:
            return
        data = output.model_dump()
        if name in ("ground", "rank_candidates") and data.get("candidates"):
            self._detections(data)
        for role, path in _planned_paths(name, data):
            self._write(role, path_msg(0.0, path))

    def _detections(self, data: dict) -> None:
        frame = self.layout.camera_frames.get(data.get("view", "top"), TOP_CAMERA_FRAME)
        dets = []
        for c in data["candidates"]:
            box = c.get("box") or {}
            if not box:
                continue
            dets.append({"header": header(0.0, frame), "id": str(c.get("grounding_id", "")),
                         "results": [{"hypothesis": {"class_id": str(c.get("category") or c.get("phrase", "")),
                                                     "score": float(c.get("score", 0.0))},
                                      "pose": {"pose": pose_msg((0, 0, 0), (1, 0, 0, 0)), "covariance": [0.0] * 36}}],
                         "bbox": {"center": {"position": {"x": 0.5 * (box["col_min"] + box["col_max"]),
                                                          "y": 0.5 * (box["row_min"] + box["row_max"])},
                                             "theta": 0.0},
                                  "size_x": float(box["col_max"] - box["col_min"]),
                                  "size_y": float(box["row_max"] - box["row_min"])}})
        self._write("detections", {"header": header(0.0, frame), "detections": dets})

    def finish(self) -> None:
        """The flown path's last points, when the record closes before the rate limit let them out."""
        with self._state_lock:
            if self._flown_dirty:
                self._publish_flown(self._last_t)


def _event_json(kind: str, data: Any, drone_id: str | None) -> str:
    """An event's JSON: wall time, kind, the drone it is of (None: the mission's), its data."""
    return json.dumps(_jsonable({"t_wall": time.time(), "kind": kind, "drone_id": drone_id, "data": data}))


def _tool_result_data(name: str, arguments: Any, output: BaseModel | None, error: str | None) -> dict:
    return {"name": name, "arguments": arguments, "error": error,
            "output": None if output is None else output.model_dump(mode="json")}


def _unique_drones(drone_ids: list[str]) -> list[str]:
    """``drone_ids``, refused when two share a namespace (their channels would mix in one record)."""
    namespaces = [Layout(d).ns for d in drone_ids]
    if len(set(namespaces)) != len(namespaces):
        raise ValueError(f"drone ids {drone_ids} share a namespace ({namespaces}): one record cannot hold them")
    return drone_ids


class FlightRecorder:
    """Writes one mission's MCAP (see the module docstring), and hands every encoded message to ``live`` when one
    is given. Thread-safe: states arrive on zenoh's thread, tool results on the event loop, observations on tool
    worker threads. A write that fails is logged and counted in ``errors``; it never stops the flight.

    One drone's record (``drone_id``: every hook writes that drone's channels, whatever id it names: the
    runtime's id and the link's may differ there) or a fleet's (``drone_ids``, a list: the drones known up front;
    a drone a hook or an attached context names later joins the record). The hooks (``drone_state``,
    ``observation``, ``tool_result``, ...) take a ``drone_id``; left out, a fleet record's tool results and events
    are the mission's own (``/events``), its other hooks the lead's (the first drone). A fleet record writes its
    metadata when it closes, once it knows every drone it holds."""

    def __init__(self, path: Path | str, *, instructions: list[str], agent: str, scenario: str | None = None,
                 seed: int | None = None, obstacles_json: str | None = None, tool_config_json: str = "",
                 drone_id: str = DEFAULT_DRONE_ID, drone_ids: list[str] | None = None, geofence: dict | None = None,
                 live: LiveSink | None = None) -> None:
        self.fleet = drone_ids is not None
        ids = _unique_drones([str(d) for d in drone_ids] if self.fleet else [drone_id])
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._drones = {d: DroneRecord(self, d) for d in ids}
        self._drones_lock = threading.Lock()  # a fleet's drones join from the link's and the tools' threads
        self.live = live
        self._file = open(self.path, "wb")  # noqa: SIM115 - open for the mission, closed by close()
        self._writer = McapWriter(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile=Profile.ROS2, library="agentic-diffusion")
        self._schema_ids: dict[str, int] = {}
        self._encoders: dict[str, Any] = {}
        self._channel_ids: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self._lock = threading.Lock()
        self._observation_lock = threading.Lock()  # one observation's messages in a row, whichever drone's
        self.errors = 0
        self.messages = 0
        self._closed = False
        self._metadata = {"instructions": json.dumps(list(instructions)), "agent": agent,
                          "scenario": scenario or "", "seed": "" if seed is None else str(seed),
                          "tool_config": tool_config_json, "layout": RECORD_LAYOUT,
                          "geofence": json.dumps(geofence) if geofence else ""}
        if not self.fleet:
            self._writer.add_metadata(MISSION_METADATA, {**self._metadata, "drone_id": drone_id,
                                                         "drone_ids": json.dumps([drone_id])})
        if obstacles_json is not None:
            now = time.time_ns()
            self._writer.add_attachment(now, now, OBSTACLES_ATTACHMENT, "application/json", obstacles_json.encode())
            self._arena(obstacles_json, geofence)

    @property
    def drone_ids(self) -> list[str]:
        """The record's drones, the lead first."""
        with self._drones_lock:
            return list(self._drones)

    @property
    def lead(self) -> DroneRecord:
        """The first drone (a one-drone record's only one); KeyError: a fleet record no drone has joined yet."""
        with self._drones_lock:
            if not self._drones:
                raise KeyError(f"{self.path}: no drone has joined this fleet record yet")
            return next(iter(self._drones.values()))

    @property
    def layout(self) -> Layout:
        """The lead's channels (a fleet record without a drone yet: the default drone's; the shared ones are the
        same in every layout)."""
        with self._drones_lock:
            return next(iter(self._drones.values())).layout if self._drones else Layout()

    def drone(self, drone_id: str | None = None) -> DroneRecord:
        """The part of ``drone_id`` (None: the lead). A one-drone record's only drone for any id; a fleet record's
        drone of that id, joining the record when it is new."""
        if drone_id is None or not self.fleet:
            return self.lead
        with self._drones_lock:
            part = self._drones.get(drone_id)
            if part is None:
                part = self._drones[drone_id] = self._joining(drone_id)
            return part

    def _joining(self, drone_id: str) -> DroneRecord:
        """The part of a drone new to a fleet record (under the drones' lock): its own, or, when another drone of
        the record has its namespace already, that drone's (logged: their channels mix)."""
        ns = Layout(drone_id).ns
        same = next((p for p in self._drones.values() if p.layout.ns == ns), None)
        if same is not None:
            log.warning("%s: drone %r shares the namespace %s with %r; their channels mix", self.path, drone_id,
                        ns, same.drone_id)
            return same
        log.info("%s: drone %r joins the record", self.path, drone_id)
        return DroneRecord(self, drone_id)

    # ---- low level ---------------------------------------------------------------------------------------------
    def _channel(self, topic: str, schema: str) -> int:
        if schema not in self._schema_ids:
            self._schema_ids[schema] = self._writer.register_schema(schema, SchemaEncoding.ROS2,
                                                                    MSGDEFS[schema].encode())
            self._encoders[schema] = serialize_dynamic(schema, MSGDEFS[schema])[schema]
        if topic not in self._channel_ids:
            self._channel_ids[topic] = self._writer.register_channel(topic, MessageEncoding.CDR,
                                                                     self._schema_ids[schema])
        return self._channel_ids[topic]

    def _write(self, role: str, message: dict | bytes, *, layout: Layout | None = None, topic: str | None = None,
               schema: str | None = None) -> None:
        """Write ``message`` (a dict for mcap_ros2's encoder, or CDR bytes already) on ``role``'s channel of
        ``layout`` (by default the lead's; the shared roles' topics are the same in every layout)."""
        layout = layout or self.layout
        topic = topic or layout.topic(role)
        schema = schema or layout.schema(role)
        with self._lock:
            if self._closed:
                return
            try:
                channel = self._channel(topic, schema)
                data = message if isinstance(message, bytes) else self._encoders[schema](message)
                now = time.time_ns()
                seq = self._sequence[topic] = self._sequence.get(topic, 0) + 1
                self._writer.add_message(channel, log_time=now, data=data, publish_time=now, sequence=seq)
                self.messages += 1
            except Exception:  # a record is a convenience: never let it stop a flight
                self.errors += 1
                log.exception("could not write %s to %s", topic, self.path)
                return
            if self.live is not None:
                try:
                    self.live.publish(topic, schema, data, log_time=now, latched=role in LATCHED)
                except Exception:  # the live view is a convenience too
                    log.exception("could not publish %s live", topic)

    def _arena(self, obstacles_json: str, geofence: dict | None) -> None:
        from world.scene import Scene

        try:
            scene = Scene.model_validate_json(obstacles_json)
        except ValueError:
            log.warning("the surveyed obstacles do not parse as a scene; the record has no arena markers")
            return
        self._write("arena", arena_markers(scene, geofence))

    def _part(self, drone_id: str | None) -> DroneRecord | None:
        """Whose channels a tool result or an event of ``drone_id`` goes to: that drone's, or None for the
        mission's own (a fleet record, no drone named)."""
        if drone_id is None and self.fleet:
            return None
        return self.drone(drone_id)

    # ---- what the hooks call -----------------------------------------------------------------------------------
    def event(self, kind: str, data: Any, *, drone_id: str | None = None) -> None:
        """An event of the mission (``drone_id`` None) or of one drone (on its ``{ns}/events``). A one-drone
        record has its drone's events channel only; a fleet record writes the mission's own on ``/events``."""
        part = self._part(drone_id)
        if part is None:
            self._write("events", {"data": _event_json(kind, data, None)}, topic=MISSION_EVENTS_TOPIC)
        elif drone_id is None:  # a one-drone record's mission event
            part._write("events", {"data": _event_json(kind, data, None)})
        else:
            part.event(kind, data)

    def drone_state(self, state: Any, *, tool_read: bool = False, drone_id: str | None = None) -> None:
        self.drone(drone_id).drone_state(state, tool_read=tool_read)

    def flight_started(self, waypoints: np.ndarray, *, drone_id: str | None = None) -> None:
        self.drone(drone_id).flight_started(waypoints)

    def flight_finished(self, *, drone_id: str | None = None) -> None:
        self.drone(drone_id).flight_finished()

    def observation(self, obs: Any, *, drone_id: str | None = None) -> None:
        self.drone(drone_id).observation(obs)

    def tracked_objects(self, t: float, objects: list[Any], *, drone_id: str | None = None) -> None:
        self.drone(drone_id).tracked_objects(t, objects)

    def tool_result(self, name: str, arguments: Any, output: BaseModel | None, error: str | None = None, *,
                    drone_id: str | None = None) -> None:
        """A finished tool call of ``drone_id`` (the runtime's drone): an event, plus its detections and planned
        paths on that drone's topics. A fleet record told no drone keeps the event only, as the mission's."""
        part = self._part(drone_id)
        if part is None:
            self.event("tool_result", _tool_result_data(name, arguments, output, error))
        else:
            part.tool_result(name, arguments, output, error)

    # ---- the one hook into a tool context ----------------------------------------------------------------------
    def attach(self, ctx: Any) -> Attachment:
        """Wrap ``ctx``'s source and drone so that everything the tools read is recorded, under that drone's
        namespace (a fleet record: once per drone's context); undo with ``detach()`` of the returned handle."""
        att = Attachment(ctx, getattr(ctx, "source", None), getattr(ctx, "drone", None))
        if att.source is None and att.drone is None:  # a test's fake tools: tool results only
            return att
        if self.fleet and att.drone is None:
            raise ValueError(f"{self.path} records a fleet: a context needs its drone, whose id names its channels")
        part = self.drone(att.drone.drone_id if self.fleet else None)
        if att.source is not None:
            ctx.source = RecordingSource(att.source, part)
        if att.drone is not None:
            ctx.drone = RecordingDrone(att.drone, part)
        return att

    def close(self) -> None:
        """Once for the whole record (a fleet mission's runtimes record with ``close=False``): the flown paths'
        last points, a fleet record's metadata (every drone it holds), the file's summary."""
        with self._drones_lock:
            ids, parts = list(self._drones), list(dict.fromkeys(self._drones.values()))
        for part in parts:
            part.finish()
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self.fleet:
                self._writer.add_metadata(MISSION_METADATA, {**self._metadata, "drone_ids": json.dumps(ids)})
            self._writer.finish()
            self._file.close()


def onboard_geofence(drone: Any) -> dict | None:
    """The geofence the onboard node enforces, as it reports it (None for a drone without a link)."""
    info = getattr(drone, "onboard_info", None)
    if info is None:
        return None
    try:
        fence = (info(GEOFENCE_QUERY_S) or {}).get("geofence")
    except Exception:  # noqa: BLE001 - a record without a geofence is still a record
        return None
    keys = ("xmin", "xmax", "ymin", "ymax", "zmin", "zmax")
    if not isinstance(fence, dict) or not all(isinstance(fence.get(k), (int, float)) for k in keys):
        return None
    return {k: float(fence[k]) for k in keys}


def _fleet_geofence(drones: list[Any]) -> dict | None:
    """The arena's geofence as the drones' nodes report it: the first one told (a fleet flies one arena; a drone
    whose node enforces another fence is logged)."""
    fences = [f for f in (onboard_geofence(d) for d in drones) if f is not None]
    if any(f != fences[0] for f in fences[1:]):
        log.warning("the fleet's drones enforce different geofences; the record draws the first: %s", fences)
    return fences[0] if fences else None


def recorder_for(ctx_or_contexts: Any, path: Path | str, *, instructions: list[str], agent: str,
                 scenario: str | None = None, seed: int | None = None, live: LiveSink | None = None) -> FlightRecorder:
    """A recorder for a mission on one context (a list of one too), or on a fleet's (a list: one record, every
    drone's channels under its own namespace; the drones share the arena, so its surveyed obstacles, the tools'
    configuration and the geofence are the first context's). ``live``: where the channels stream as well; by
    default the process's live Foxglove server, when one runs. Attach each context, close the record once."""
    if live is None:
        live = current_live()
    contexts = list(ctx_or_contexts) if isinstance(ctx_or_contexts, (list, tuple)) else [ctx_or_contexts]
    if not contexts:
        raise ValueError("a flight record needs at least one drone's context")
    lead = contexts[0]
    obstacle_map = getattr(lead, "obstacle_map", None)
    scene = getattr(obstacle_map, "surveyed_scene", None)
    config = getattr(lead, "config", None)
    drones = [getattr(c, "drone", None) for c in contexts]
    # a fleet's drones by the ids their links give; a context without a drone joins when a tool result names it
    fleet = list(dict.fromkeys(_drone_id(d) for d in drones if d is not None)) if len(contexts) > 1 else None
    return FlightRecorder(path, instructions=instructions, agent=agent, scenario=scenario, seed=seed,
                          obstacles_json=None if scene is None else scene.model_dump_json(),
                          tool_config_json=config.model_dump_json() if config is not None else "",
                          drone_id=_drone_id(drones[0]), drone_ids=fleet, geofence=_fleet_geofence(drones), live=live)


def _drone_id(drone: Any) -> str:
    return str(getattr(drone, "drone_id", "") or DEFAULT_DRONE_ID)


def _planned_paths(name: str, data: dict) -> list[tuple[str, list]]:
    """(role, path) of the planned paths in a tool's output: the legs ``execute_mission`` flew (the mission's
    plan), or a ``plan_trajectory`` preview."""
    if name == "execute_mission":
        return [("planned", leg["planned_path_world"]) for leg in data.get("legs", [])
                if leg.get("planned_path_world")]
    if name == "plan_trajectory" and data.get("path_world"):
        return [("preview", data["path_world"])]
    return []


@dataclass
class Attachment:
    ctx: Any
    source: Any
    drone: Any

    def detach(self) -> None:
        if self.source is not None:
            self.ctx.source = self.source
        if self.drone is not None:
            self.ctx.drone = self.drone


class RecordingSource:
    """An ``ObservationSource`` that records what the wrapped one delivers, into its drone's part of the record."""

    def __init__(self, inner: Any, recorder: DroneRecord | FlightRecorder) -> None:
        self.inner, self.recorder = inner, recorder

    def __getattr__(self, name: str) -> Any:  # top_camera and whatever else the wrapped source offers
        return getattr(self.inner, name)

    def observe(self, drone_state: Any, t: float) -> Any:
        obs = self.inner.observe(drone_state, t)
        self.recorder.observation(obs)
        return obs

    def tracked_objects(self, t: float) -> list[Any]:
        objects = self.inner.tracked_objects(t)
        self.recorder.tracked_objects(t, objects)
        return objects


class RecordingDrone:
    """A ``drone_link.drone.Drone`` that records every state the tools see (``state``, ``wait_for``'s predicate,
    ``fly_path``'s states), each leg it flies and every command with its reply."""

    def __init__(self, inner: Any, recorder: DroneRecord | FlightRecorder) -> None:
        self.inner, self.recorder = inner, recorder

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    @property
    def drone_id(self) -> str:
        return self.inner.drone_id

    def state(self) -> Any:
        st = self.inner.state()
        self.recorder.drone_state(st, tool_read=threading.current_thread().name.startswith(TOOL_THREAD_PREFIX))
        return st

    def wait_for(self, pred, timeout_s: float, *, sim_timeout_s: float | None = None) -> Any:
        def seen(st):
            self.recorder.drone_state(st)
            return pred(st)

        return self.inner.wait_for(seen, timeout_s, sim_timeout_s=sim_timeout_s)

    def fly_path(self, waypoints: np.ndarray, *, timeout_s: float, monitor: Any = None, on_state: Any = None) -> Any:
        def seen(st):
            self.recorder.drone_state(st)
            if on_state is not None:
                on_state(st)

        self.recorder.flight_started(waypoints)
        try:
            result = self.inner.fly_path(waypoints, timeout_s=timeout_s, monitor=monitor, on_state=seen)
        finally:
            self.recorder.flight_finished()
        self.recorder.event("flight", {"waypoints": np.asarray(waypoints, float).round(4).tolist(),
                                       "status": str(result.status), "reason": result.reason})
        return result

    def command(self, name: str, timeout_s: float = 2.0, *, arg: float | None = None) -> Any:
        reply = self.inner.command(name, timeout_s, arg=arg)
        self.recorder.event("command", {"name": name, "arg": arg, "accepted": bool(reply.accepted),
                                        "reason": reply.reason})
        return reply

    def subscribe_events(self, cb):
        return self.inner.subscribe_events(cb)

    def close(self) -> None:
        self.inner.close()
