"""Flight records: one MCAP file per mission, in ROS 2 message schemas, so Foxglove or any ROS 2 tool opens it
and ``agentic-diffusion replay`` can re-run the ground side from it.

Hooked in at one place: :meth:`FlightRecorder.attach` wraps a ``ToolContext``'s observation source and drone, so
every observation the tools take and every drone state they see is written, and the tool runtime hands it every
tool call and result (:meth:`ToolRuntime.recording <server.tool_runtime.ToolRuntime.recording>`). REST missions
and ``demo`` both run through that.

Topics (log time: wall clock; header stamps: the drone link's node time, the clock the tools see)::

    /top/image/compressed    sensor_msgs/CompressedImage   PNG, one per observation
    /top/camera_info         sensor_msgs/CameraInfo        K, no distortion (frames are rectified)
    /fpv/image/compressed    sensor_msgs/CompressedImage   PNG
    /fpv/depth               sensor_msgs/Image             32FC1, metres along the optical axis (0 = no reading)
    /fpv/camera_info         sensor_msgs/CameraInfo
    /tf                      tf2_msgs/TFMessage            world -> base_link, world -> top_camera / fpv_camera
                                                           (optical frames: x right, y down, z forward)
    /drone/pose              geometry_msgs/PoseStamped     every drone state the tools saw
    /drone/state             std_msgs/String               the same states in full (JSON: t, x[13], mode, flags,
                                                           seq, leg_id, progress), what replay flies
    /drone/state_reads       std_msgs/String               JSON {seq, t}: each state a tool read (``state()`` on a
                                                           tool worker thread), in order: what replay hands back
    /tracked/<id>            geometry_msgs/PoseStamped     each tracked object whenever the tools read them
    /tracked_objects         std_msgs/String               JSON list of the tracked objects (id, category, x, y, z)
    /detections              vision_msgs/Detection2DArray  ``ground`` / ``rank_candidates`` boxes (frame_id = view)
    /plan/legs               nav_msgs/Path                 the mission's legs as execute_mission planned them
    /plan/preview            nav_msgs/Path                 plan_trajectory previews
    /observation             std_msgs/String               JSON: sequence number, t, the drone pose the frames
                                                           were taken at, its motion-capture sample
    /events                  std_msgs/String               JSON: tool calls and results, the mission's events

Metadata ``mission``: instructions (JSON), agent, scenario, seed, the tools' configuration (JSON); attachment ``surveyed_obstacles.json``: the
arena and its obstacles without labels (what ``tools.context.ObstacleMap`` holds), so replay plans around the
same obstacles.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap_ros2.writer import Writer
from pydantic import BaseModel
from scipy.spatial.transform import Rotation

from server.ros2_msgdefs import MSGDEFS
from server.tool_runtime import TOOL_THREAD_PREFIX

log = logging.getLogger(__name__)

WORLD_FRAME = "world"
DRONE_FRAME = "base_link"
CAMERA_FRAMES = {"top": "top_camera", "fpv": "fpv_camera"}
RECORD_NAME = "flight.mcap"  # a mission's record, beside its other artefacts
OBSTACLES_ATTACHMENT = "surveyed_obstacles.json"
MISSION_METADATA = "mission"
TOPICS = ("/top/image/compressed", "/top/camera_info", "/fpv/image/compressed", "/fpv/depth", "/fpv/camera_info",
          "/tf", "/drone/pose", "/drone/state", "/drone/state_reads", "/tracked_objects", "/detections", "/plan/legs", "/plan/preview", "/observation",
          "/events")
_SCHEMA_OF = {"/top/image/compressed": "sensor_msgs/CompressedImage", "/fpv/image/compressed":
              "sensor_msgs/CompressedImage", "/fpv/depth": "sensor_msgs/Image", "/top/camera_info":
              "sensor_msgs/CameraInfo", "/fpv/camera_info": "sensor_msgs/CameraInfo", "/tf": "tf2_msgs/TFMessage",
              "/drone/pose": "geometry_msgs/PoseStamped", "/detections": "vision_msgs/Detection2DArray",
              "/plan/legs": "nav_msgs/Path", "/plan/preview": "nav_msgs/Path"}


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
    tx, ty, tz = (float(v) for v in translation)
    return {"header": header(t, parent), "child_frame_id": child,
            "transform": {"translation": {"x": tx, "y": ty, "z": tz}, "rotation": {"x": x, "y": y, "z": z, "w": w}}}


def png_bytes(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(np.asarray(rgb, np.uint8)[..., ::-1]))
    if not ok:  # pragma: no cover - only for malformed arrays
        raise ValueError("could not encode an image as PNG")
    return buf.tobytes()


def state_json(state: Any) -> dict:
    """The fields of a ``drone_link.ground.DroneState`` that replay needs."""
    return {"t": float(state.t), "x": [float(v) for v in np.asarray(state.x, float)], "mode": int(state.mode),
            "flags": int(state.flags), "seq": int(state.seq), "leg_id": int(getattr(state, "leg_id", 0)),
            "progress": float(getattr(state, "progress", 0.0))}


def _jsonable(value: Any) -> Any:
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    return json.loads(json.dumps(value, default=str))


class FlightRecorder:
    """Writes one mission's MCAP (see the module docstring). Thread-safe: states arrive on zenoh's thread, tool
    results on the event loop, observations on tool worker threads. A write that fails is logged and counted in
    ``errors``; it never stops the flight."""

    def __init__(self, path: Path | str, *, instructions: list[str], agent: str, scenario: str | None = None,
                 seed: int | None = None, obstacles_json: str | None = None, tool_config_json: str = "") -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - open for the mission, closed by close()
        self._writer = Writer(self._file)
        self._schemas = {name: self._writer.register_msgdef(name, text) for name, text in MSGDEFS.items()}
        self._lock = threading.Lock()
        self._last_state_seq: int | None = None
        self._observations = 0
        self.errors = 0
        self.messages = 0
        self._closed = False
        self._writer.add_metadata(MISSION_METADATA, {"instructions": json.dumps(list(instructions)), "agent": agent,
                                                     "scenario": scenario or "", "seed": "" if seed is None else
                                                     str(seed), "tool_config": tool_config_json})
        if obstacles_json is not None:
            now = time.time_ns()
            self._writer.add_attachment(now, now, OBSTACLES_ATTACHMENT, "application/json", obstacles_json.encode())

    # ---- low level ---------------------------------------------------------------------------------------------
    def _write(self, topic: str, message: dict, schema: str | None = None) -> None:
        name = schema or _SCHEMA_OF.get(topic, "std_msgs/String")
        with self._lock:
            if self._closed:
                return
            try:
                self._writer.write_message(topic, self._schemas[name], message, log_time=time.time_ns())
                self.messages += 1
            except Exception:  # a record is a convenience: never let it stop a flight
                self.errors += 1
                log.exception("could not write %s to %s", topic, self.path)

    def _json(self, topic: str, data: Any) -> None:
        self._write(topic, {"data": json.dumps(_jsonable(data))})

    # ---- what the hooks call -----------------------------------------------------------------------------------
    def event(self, kind: str, data: Any) -> None:
        self._json("/events", {"t_wall": time.time(), "kind": kind, "data": data})

    def drone_state(self, state: Any, *, tool_read: bool = False) -> None:
        if state is None:
            return
        if tool_read:
            self._json("/drone/state_reads", {"seq": int(state.seq), "t": float(state.t)})
        if state.seq == self._last_state_seq:
            return
        self._last_state_seq = state.seq
        x = np.asarray(state.x, float)
        self._write("/drone/pose", {"header": header(state.t, WORLD_FRAME), "pose": pose_msg(x[0:3], x[6:10])})
        self._json("/drone/state", state_json(state))
        self._write("/tf", {"transforms": [_transform(state.t, WORLD_FRAME, DRONE_FRAME, x[0:3], x[6:10])]})

    def observation(self, obs: Any) -> None:
        """Both views, depth, camera infos and the camera poses of one ``world.observation.Observation``."""
        t = float(obs.t)
        self._write("/top/image/compressed", {"header": header(t, CAMERA_FRAMES["top"]), "format": "png",
                                              "data": png_bytes(obs.top_rgb)})
        self._write("/fpv/image/compressed", {"header": header(t, CAMERA_FRAMES["fpv"]), "format": "png",
                                              "data": png_bytes(obs.fpv_rgb)})
        depth = np.ascontiguousarray(np.asarray(obs.fpv_depth, "<f4"))
        self._write("/fpv/depth", {"header": header(t, CAMERA_FRAMES["fpv"]), "height": depth.shape[0],
                                   "width": depth.shape[1], "encoding": "32FC1", "is_bigendian": 0,
                                   "step": depth.shape[1] * 4, "data": depth.tobytes()})
        transforms = []
        for view, cam in (("top", obs.top_camera), ("fpv", obs.fpv_camera)):
            self._write(f"/{view}/camera_info", camera_info_msg(cam, t, CAMERA_FRAMES[view]))
            transforms.append(_transform(t, WORLD_FRAME, CAMERA_FRAMES[view], cam.t_wc, quaternion_of(cam.R_wc)))
        self._write("/tf", {"transforms": transforms})
        mocap = getattr(obs, "mocap", None)
        self._json("/observation", {"seq": self._observations, "t": t,
                                    "drone_position": np.asarray(obs.drone_position, float).tolist(),
                                    "drone_quaternion": np.asarray(obs.drone_quaternion, float).tolist(),
                                    "drone_yaw": float(obs.drone_yaw),
                                    "mocap": None if mocap is None else mocap.model_dump(mode="json")})
        self._observations += 1

    def tracked_objects(self, t: float, objects: list[Any]) -> None:
        items = []
        for o in objects:
            item = {"id": str(o.id), "category": str(o.category), "x": float(o.x), "y": float(o.y),
                    "z": float(getattr(o, "z", 0.0)), "yaw": float(getattr(o, "yaw", 0.0))}
            items.append(item)
            h = item["yaw"] / 2
            self._write(f"/tracked/{item['id']}", {"header": header(t, WORLD_FRAME), "pose": pose_msg(
                (item["x"], item["y"], item["z"]), (np.cos(h), 0.0, 0.0, np.sin(h)))}, "geometry_msgs/PoseStamped")
        self._json("/tracked_objects", {"t": float(t), "objects": items})

    def tool_result(self, name: str, arguments: Any, output: BaseModel | None, error: str | None = None) -> None:
        """A finished tool call: an event, plus its detections and planned paths on their own topics."""
        self.event("tool_result", {"name": name, "arguments": arguments, "error": error,
                                   "output": None if output is None else output.model_dump(mode="json")})
        if output is None:
            return
        data = output.model_dump()
        if name in ("ground", "rank_candidates") and data.get("candidates"):
            self._detections(data)
        for topic, path in _planned_paths(name, data):
            self._write(topic, {"header": header(0.0, WORLD_FRAME), "poses": [
                {"header": header(0.0, WORLD_FRAME), "pose": pose_msg(p, (1.0, 0.0, 0.0, 0.0))} for p in path]})

    def _detections(self, data: dict) -> None:
        view = data.get("view", "top")
        dets = []
        for c in data["candidates"]:
            box = c.get("box") or {}
            if not box:
                continue
            dets.append({"header": header(0.0, CAMERA_FRAMES.get(view, view)), "id": str(c.get("grounding_id", "")),
                         "results": [{"hypothesis": {"class_id": str(c.get("category") or c.get("phrase", "")),
                                                     "score": float(c.get("score", 0.0))},
                                      "pose": {"pose": pose_msg((0, 0, 0), (1, 0, 0, 0)), "covariance": [0.0] * 36}}],
                         "bbox": {"center": {"position": {"x": 0.5 * (box["col_min"] + box["col_max"]),
                                                          "y": 0.5 * (box["row_min"] + box["row_max"])},
                                             "theta": 0.0},
                                  "size_x": float(box["col_max"] - box["col_min"]),
                                  "size_y": float(box["row_max"] - box["row_min"])}})
        self._write("/detections", {"header": header(0.0, CAMERA_FRAMES.get(view, view)), "detections": dets})

    # ---- the one hook into a tool context ----------------------------------------------------------------------
    def attach(self, ctx: Any) -> Attachment:
        """Wrap ``ctx``'s source and drone so that everything the tools read is recorded; undo with
        ``detach()`` of the returned handle."""
        att = Attachment(ctx, getattr(ctx, "source", None), getattr(ctx, "drone", None))
        if att.source is not None:  # a context without them (a test's fake tools) records tool results only
            ctx.source = RecordingSource(att.source, self)
        if att.drone is not None:
            ctx.drone = RecordingDrone(att.drone, self)
        return att

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.close()


def recorder_for(ctx: Any, path: Path | str, *, instructions: list[str], agent: str, scenario: str | None = None,
                 seed: int | None = None) -> FlightRecorder:
    """A recorder for a mission on ``ctx`` (its surveyed obstacles go into the record)."""
    obstacle_map = getattr(ctx, "obstacle_map", None)
    scene = getattr(obstacle_map, "surveyed_scene", None)
    config = getattr(ctx, "config", None)
    return FlightRecorder(path, instructions=instructions, agent=agent, scenario=scenario, seed=seed,
                          obstacles_json=None if scene is None else scene.model_dump_json(),
                          tool_config_json=config.model_dump_json() if config is not None else "")


def _planned_paths(name: str, data: dict) -> list[tuple[str, list]]:
    """(topic, path) of the planned paths in a tool's output: the legs ``execute_mission`` flew (the mission's
    plan), or a ``plan_trajectory`` preview."""
    if name == "execute_mission":
        return [("/plan/legs", leg["planned_path_world"]) for leg in data.get("legs", [])
                if leg.get("planned_path_world")]
    if name == "plan_trajectory" and data.get("path_world"):
        return [("/plan/preview", data["path_world"])]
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
    """An ``ObservationSource`` that records what the wrapped one delivers."""

    def __init__(self, inner: Any, recorder: FlightRecorder) -> None:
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
    ``fly_path``'s states) and every command with its reply."""

    def __init__(self, inner: Any, recorder: FlightRecorder) -> None:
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

        result = self.inner.fly_path(waypoints, timeout_s=timeout_s, monitor=monitor, on_state=seen)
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
