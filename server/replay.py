"""``agentic-diffusion replay F``: re-run the ground side of a recorded mission and compare its plan.

The record (``server/flight_record.py``) holds what the ground saw: every observation (both views, depth, camera
intrinsics and poses), the tracked objects, every drone state the tools read, the request, the surveyed
obstacles. Replay builds a ``ToolContext`` on those — :class:`RecordedObservations` serves the observations in the
order they were taken, :class:`RecordedDrone` plays the recorded drone states back (a flight ends where the
monitor of the replayed ground side says it ends, on the recorded states) — runs the same requests through the
same agent and tools (detector, view choice, diffusion planners), writes a record of its own and compares the
mission's legs (``/plan/legs``, the legs ``execute_mission`` planned and flew) with the original's: same number of legs, each within ``tolerance_m`` (the largest distance of a
replayed waypoint from the original path and back).

A record has no simulator in it: replay reads pixels and poses only, as a site does.

A fleet mission's record holds several drones (metadata ``drone_ids``): replay re-runs one of them (``--drone``;
by default the lead, the first) on its own observations and states, and its report says which.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

from control.quadrotor import yaw_of
from drone_link.drone import CommandReply, FlightResult, FlightStatus, Telemetry
from drone_link.ground.leg_flight import monitor_verdict
from drone_link.wire.messages import Mode
from server.agents.fleet_split import share_instruction
from server.flight_record import (
    MISSION_EVENTS_TOPIC,
    MISSION_METADATA,
    OBSTACLES_ATTACHMENT,
    RECORD_LAYOUT,
    RECORD_NAME,
    Layout,
)
from world.camera import PinholeCamera
from world.observation import Observation
from world.tracking import MocapSample, TrackedObject

DEFAULT_TOLERANCE_M = 0.05
REPLAY_REACH_M = 0.15  # without a monitor, a replayed flight ends at the first recorded state this near the goal
_OBSERVATION_PARTS = ("top_image", "fpv_image", "fpv_depth", "top_info", "fpv_info")
_OTHER_OBSERVATION = "other_observation_pose"  # the end of another drone's observation, in a fleet's record


class RecordError(ValueError):
    """A file that is not a usable flight record; the message says what is missing."""


@dataclass
class FlightRecord:
    instructions: list[str]
    agent: str
    scenario: str | None
    seed: int | None
    observations: list[Observation]
    states: list[Telemetry]
    tracked: list[tuple[float, list[TrackedObject]]]
    planned_legs: list[np.ndarray]
    surveyed_scene_json: str | None
    tool_config_json: str | None = None
    state_reads: list[int] = field(default_factory=list)  # seqs of the states the tools read, in order
    topics: set[str] = field(default_factory=set)
    drone_id: str = "drone0"  # the drone this reads: the only one, or the one of a fleet's record asked for
    drone_ids: list[str] = field(default_factory=lambda: ["drone0"])  # every drone of the record, the lead first


def _seconds(stamp: Any) -> float:
    return int(stamp.sec) + int(stamp.nanosec) * 1e-9


def _xyz(v: Any) -> np.ndarray:
    return np.array([v.x, v.y, v.z], float)


def _wxyz(q: Any) -> np.ndarray:
    return np.array([q.w, q.x, q.y, q.z], float)


def _camera(info: Any, transform: Any) -> PinholeCamera:
    q = transform.rotation
    rot = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    return PinholeCamera(int(info.width), int(info.height), float(info.k[0]), float(info.k[4]), float(info.k[2]),
                         float(info.k[5]), rot, _xyz(transform.translation))


def _image(msg: Any) -> np.ndarray:
    bgr = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise RecordError(f"an image ({msg.format}) in the record does not decode")
    return np.ascontiguousarray(bgr[..., ::-1])


class _Assembler:
    """Puts one observation back together from its messages (they are written in a row, ending with the
    observation's drone pose)."""

    def __init__(self, layout: Layout) -> None:
        self.frames = layout.camera_frames
        self.parts: dict[str, Any] = {}
        self.observations: list[Observation] = []

    def add(self, role: str, msg: Any) -> None:
        if role == "tf":
            for tr in msg.transforms:
                if tr.child_frame_id in self.frames.values():
                    self.parts[tr.child_frame_id] = tr.transform
        elif role in _OBSERVATION_PARTS or role == "mocap_pose":
            self.parts[role] = msg
        elif role == "observation_pose":
            self._finish(msg)
        elif role == _OTHER_OBSERVATION:  # another drone's observation ended: its shared parts were not ours
            self.parts = {}

    def _finish(self, pose_msg: Any) -> None:
        p, t = self.parts, _seconds(pose_msg.header.stamp)
        q = _wxyz(pose_msg.pose.orientation)
        try:
            depth_msg = p["fpv_depth"]
            depth = np.frombuffer(bytes(depth_msg.data), "<f4").reshape(depth_msg.height, depth_msg.width).copy()
            mocap = p.get("mocap_pose")
            if mocap is not None:  # its stamp is the capture time; it arrived with the observation
                mq = _wxyz(mocap.pose.orientation)
                mocap = MocapSample(t=_seconds(mocap.header.stamp), t_received=t,
                                    position=tuple(_xyz(mocap.pose.position)), quaternion=tuple(mq), yaw=yaw_of(mq))
            obs = Observation(t=t, top_rgb=_image(p["top_image"]), fpv_rgb=_image(p["fpv_image"]), fpv_depth=depth,
                              top_camera=_camera(p["top_info"], p[self.frames["top"]]),
                              fpv_camera=_camera(p["fpv_info"], p[self.frames["fpv"]]),
                              drone_position=_xyz(pose_msg.pose.position), drone_quaternion=q, drone_yaw=yaw_of(q),
                              mocap=mocap)
        except KeyError as e:
            raise RecordError(f"observation {len(self.observations) + 1} lacks {e.args[0]}; the record is "
                              "incomplete") from None
        self.observations.append(obs)
        self.parts = {}


def _state(odom: Any, diagnostics: Any) -> Telemetry:
    """A drone state from its odometry (pose, body-frame twist) and diagnostics (the exact scalars)."""
    v = {kv.key: kv.value for kv in diagnostics.status[0].values}
    q = _wxyz(odom.pose.pose.orientation)
    rot = Rotation.from_quat([q[1], q[2], q[3], q[0]])
    x = np.concatenate([_xyz(odom.pose.pose.position), rot.apply(_xyz(odom.twist.twist.linear)), q,
                        _xyz(odom.twist.twist.angular)])
    return Telemetry(t=float(v["t"]), x=x, mode=Mode(int(v["mode_id"])), seq=int(v["seq"]), flags=int(v["flags"]),
                     leg_id=int(v["leg_id"]), progress=float(v["progress"]), solve_ms=float(v["solve_ms"]),
                     escapes=int(v["escapes"]), ref_seq=int(v["ref_seq"]), ref_stamp=float(v["ref_stamp"]))


def _tracked(msg: Any) -> tuple[float, list[TrackedObject]]:
    objects = []
    for d in msg.detections:
        c = d.bbox.center
        objects.append(TrackedObject(id=d.id, category=d.results[0].hypothesis.class_id, x=c.position.x,
                                     y=c.position.y, z=c.position.z, yaw=yaw_of(_wxyz(c.orientation))))
    return _seconds(msg.header.stamp), objects


def _drones(meta: dict[str, str], drone_id: str | None) -> tuple[Layout, list[str], dict[str, str]]:
    """The layout of the drone to read (``drone_id``; None: the lead), every drone of the record, and the role of
    each topic for that drone (another drone's observation pose ends an observation that is not its)."""
    ids = json.loads(meta["drone_ids"]) if meta.get("drone_ids") else [meta.get("drone_id") or "drone0"]
    if drone_id is not None and drone_id not in ids:
        raise RecordError(f"the record holds drone{'s' if len(ids) > 1 else ''} {', '.join(ids)}, not {drone_id!r}")
    layout = Layout(drone_id or ids[0])
    roles = {topic: role for role, (topic, _) in layout.channels().items()}
    for other in ids:
        roles.setdefault(Layout(other).topic("observation_pose"), _OTHER_OBSERVATION)
    return layout, ids, roles


def read_record(path: Path | str, drone_id: str | None = None) -> FlightRecord:
    """Everything replay needs from an MCAP flight record, of ``drone_id`` (None: the lead, a one-drone record's
    only drone); :class:`RecordError` when it is not one or does not hold that drone."""
    path = Path(path)
    if not path.is_file():
        raise RecordError(f"no flight record at {path}; `demo` writes out/demo/{RECORD_NAME}, REST missions "
                          f"<artifacts>/<mission id>/{RECORD_NAME}")
    states, tracked, legs, topics, reads, shares = {}, [], [], set(), [], []
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            meta = next((m.metadata for m in reader.iter_metadata() if m.name == MISSION_METADATA), None)
            if summary is None or meta is None:
                raise RecordError(f"{path} has no '{MISSION_METADATA}' metadata: not a flight record of this system")
            if meta.get("layout") != RECORD_LAYOUT:
                raise RecordError(f"{path} was written by an earlier version of this system (untyped /drone/... "
                                  "topics); record the mission again to replay it")
            scene = next((a.data.decode() for a in reader.iter_attachments() if a.name == OBSTACLES_ATTACHMENT), None)
            layout, drone_ids, roles = _drones(meta, drone_id)
            obs, odom = _Assembler(layout), None
            for _, channel, _, msg in reader.iter_decoded_messages(log_time_order=False):
                topics.add(channel.topic)
                role = roles.get(channel.topic)
                if role == "odom":
                    odom = msg
                elif role == "diagnostics":  # written right after its state's odometry
                    if odom is None or _seconds(odom.header.stamp) != _seconds(msg.header.stamp):
                        raise RecordError(f"{path}: a state's diagnostics came without its odometry")
                    st = _state(odom, msg)
                    states[st.seq] = st
                elif role == "state_reads":
                    reads.append(int(msg.data))
                elif role == "tracked":
                    tracked.append(_tracked(msg))
                elif role == "planned":
                    legs.append(np.array([_xyz(p.pose.position) for p in msg.poses], float).reshape(-1, 3))
                elif role is not None:
                    obs.add(role, msg)
                elif channel.topic == MISSION_EVENTS_TOPIC and len(drone_ids) > 1:
                    shares.append(_share(msg.data, layout.drone_id))
    except (McapError, OSError, ValueError, KeyError) as e:
        if isinstance(e, RecordError):
            raise
        raise RecordError(f"{path} is not a readable MCAP flight record ({type(e).__name__}: {e})") from None
    instructions = json.loads(meta["instructions"])
    if any(s is not None for s in shares):
        # a fleet's drone flew its share of each request, not the request: that is what it replays
        instructions = [share_instruction(s) for s in shares if s]
    return FlightRecord(instructions=instructions, agent=meta.get("agent", "offline"),
                        scenario=meta.get("scenario") or None, seed=int(meta["seed"]) if meta.get("seed") else None,
                        observations=obs.observations, states=sorted(states.values(), key=lambda s: (s.t, s.seq)),
                        tracked=tracked, planned_legs=legs, surveyed_scene_json=scene,
                        tool_config_json=meta.get("tool_config") or None, state_reads=reads, topics=topics,
                        drone_id=layout.drone_id, drone_ids=drone_ids)


def _share(event_json: str, drone_id: str) -> list[str] | None:
    """``drone_id``'s targets in a fleet mission's assignment event (``server.agents.fleet_split``); None for
    any other event."""
    event = json.loads(event_json)
    if event.get("kind") != "fleet_assignment":
        return None
    return list((event.get("data") or {}).get("shares", {}).get(drone_id) or [])


# ---- the recorded world --------------------------------------------------------------------------------------------

class RecordedObservations:
    """An ``ObservationSource`` serving the recorded observations in the order they were taken (a replay that
    asks for more than were recorded gets the last one again). Each one moves ``drone`` on to the state the
    original observation was taken at, so what the tools read next (the plan's start) is what they read then;
    ``mismatches`` says where the replay ran ahead of the record or asked for more."""

    def __init__(self, record: FlightRecord, drone: RecordedDrone) -> None:
        if not record.observations:
            raise RecordError("the record holds no observation: nothing to replay")
        self.record, self.drone = record, drone
        self.served = 0
        self.mismatches: list[str] = []

    @property
    def top_camera(self) -> PinholeCamera:
        return self.record.observations[0].top_camera

    def observe(self, drone_state: Any, t: float) -> Observation:
        obs = self.record.observations[min(self.served, len(self.record.observations) - 1)]
        if self.served >= len(self.record.observations):
            self.mismatches.append(f"observation {self.served + 1} asked for; the record has "
                                   f"{len(self.record.observations)}")
        elif not self.drone.seek(obs.t):
            self.mismatches.append(f"observation {self.served + 1}: the replayed drone is at t={t:.3f} s, past the "
                                   f"recorded observation's {obs.t:.3f} s")
        self.served += 1
        return obs

    def tracked_objects(self, t: float) -> list[TrackedObject]:
        earlier = [objs for tr, objs in self.record.tracked if tr <= t + 1e-9]
        if earlier:
            return earlier[-1]
        return self.record.tracked[0][1] if self.record.tracked else []


class RecordedDrone:
    """A ``drone_link.drone.Drone`` that plays the recorded states back: ``wait_for`` and ``fly_path`` move along
    the recorded timeline to the first state their predicate / monitor accepts; each observation moves it on to
    the state that observation was taken at (:meth:`seek`). Commands are accepted."""

    def __init__(self, states: list[Telemetry], drone_id: str = "replay") -> None:
        if not states:
            raise RecordError("the record holds no drone state: nothing to replay")
        self.states = states
        self.cursor = 0
        self.drone_id = drone_id

    def state(self) -> Telemetry:
        return self.states[self.cursor]

    def seek(self, t: float) -> bool:
        """On to the last recorded state at or before ``t``; False when the cursor is already past it."""
        if self.states[self.cursor].t > t + 1e-9:
            return False
        while self.cursor + 1 < len(self.states) and self.states[self.cursor + 1].t <= t + 1e-9:
            self.cursor += 1
        return True

    def wait_for(self, pred, timeout_s: float, *, sim_timeout_s: float | None = None) -> Telemetry | None:
        for i in range(self.cursor, len(self.states)):
            if pred(self.states[i]):
                self.cursor = i
                return self.states[i]
        return None

    def fly_path(self, waypoints: np.ndarray, *, timeout_s: float, monitor: Any = None,
                 on_state: Any = None) -> FlightResult:
        goal = np.asarray(waypoints, float)[-1]
        start = self.cursor
        verdict = (FlightStatus.FAILED, "the record ends before this flight did")
        for i in range(self.cursor + 1, len(self.states)):
            st = self.states[i]
            self.cursor = i
            if on_state is not None:
                on_state(st)
            said = monitor_verdict(monitor(st)) if monitor is not None else (
                (FlightStatus.REACHED, "replay: at the goal") if np.linalg.norm(st.p - goal) <= REPLAY_REACH_M
                else None)
            if said is not None:
                verdict = said
                break
        flown = self.states[start:self.cursor + 1]
        return FlightResult(status=verdict[0], reason=verdict[1], t=np.array([s.t for s in flown]),
                            states=np.array([s.x for s in flown]).reshape(-1, 13), events=[],
                            collided=any(s.collided for s in flown), replans=0)

    def command(self, name: str, timeout_s: float = 2.0, *, arg: float | None = None) -> CommandReply:
        return CommandReply(accepted=True, reason="replay", mode=self.state().mode)

    def subscribe_events(self, cb):
        return lambda: None

    def close(self) -> None:
        pass


def replay_context(record: FlightRecord) -> Any:
    """A ``ToolContext`` on the record: its observations, its drone states, its surveyed obstacles."""
    from tools.context import ObstacleMap, ToolConfig, ToolContext
    from world.scene import Scene

    if record.surveyed_scene_json is None:
        raise RecordError(f"the record has no {OBSTACLES_ATTACHMENT}: replay needs the arena and its obstacles")
    scene = Scene.model_validate_json(record.surveyed_scene_json)
    config = ToolConfig.model_validate_json(record.tool_config_json) if record.tool_config_json else ToolConfig()
    drone = RecordedDrone(record.states, drone_id=record.drone_id)
    return ToolContext(source=RecordedObservations(record, drone), drone=drone, arena=scene.arena,
                       obstacle_map=ObstacleMap(scene), config=config)


# ---- comparing plans -----------------------------------------------------------------------------------------------

def _point_to_path(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance [m] of each point (N, 3) to the polyline ``path`` (M, 3)."""
    if len(path) == 1:
        return np.linalg.norm(points - path[0], axis=1)
    a, b = path[:-1], path[1:]
    ab = b - a
    denom = np.maximum((ab * ab).sum(1), 1e-12)
    s = np.clip(((points[:, None, :] - a[None]) * ab[None]).sum(2) / denom[None], 0.0, 1.0)
    nearest = a[None] + s[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - nearest, axis=2).min(1)


def path_deviation(a: np.ndarray, b: np.ndarray) -> float:
    """The larger of: the farthest waypoint of ``a`` from path ``b``, and of ``b`` from ``a`` [m]."""
    a, b = np.asarray(a, float).reshape(-1, 3), np.asarray(b, float).reshape(-1, 3)
    if len(a) == 0 or len(b) == 0:
        return 0.0 if len(a) == len(b) else float("inf")
    return float(max(_point_to_path(a, b).max(), _point_to_path(b, a).max()))


@dataclass
class ReplayReport:
    record: str
    replayed_record: str
    legs_recorded: int
    legs_replayed: int
    deviations_m: list[float]
    tolerance_m: float
    differences: list[str]
    drone_id: str = "drone0"  # the drone replayed
    drone_ids: list[str] = field(default_factory=lambda: ["drone0"])  # the record's drones

    @property
    def reproduced(self) -> bool:
        return not self.differences

    def lines(self) -> list[str]:
        out = [f"record:   {self.record} ({self.legs_recorded} planned legs)",
               f"replayed: {self.replayed_record} ({self.legs_replayed} planned legs)"]
        if len(self.drone_ids) > 1:  # a fleet's record: one drone of it at a time
            out.insert(1, f"drone:    {self.drone_id} (the record holds {', '.join(self.drone_ids)}; --drone picks "
                          "another)")
        for i, d in enumerate(self.deviations_m, 1):
            out.append(f"  leg {i}: largest deviation {d * 100:.1f} cm "
                       f"({'within' if d <= self.tolerance_m else 'beyond'} {self.tolerance_m * 100:.0f} cm)")
        out += [f"  difference: {d}" for d in self.differences]
        out.append("plan reproduced" if self.reproduced else "plan NOT reproduced")
        return out


def compare_plans(recorded: list[np.ndarray], replayed: list[np.ndarray], tolerance_m: float) -> tuple[
        list[float], list[str]]:
    deviations = [path_deviation(a, b) for a, b in zip(recorded, replayed, strict=False)]
    differences = [f"leg {i}: replayed path deviates {d * 100:.1f} cm from the recorded one"
                   for i, d in enumerate(deviations, 1) if d > tolerance_m]
    if len(recorded) != len(replayed):
        differences.append(f"{len(recorded)} legs were planned in the record, {len(replayed)} in the replay")
    return deviations, differences


async def replay(path: Path | str, out: Path, *, tolerance_m: float = DEFAULT_TOLERANCE_M,
                 drone_id: str | None = None) -> ReplayReport:
    """Re-run the record's requests on its observations and drone states (``drone_id``'s of a fleet's record;
    None: the lead); compare the planned legs."""
    from server.demo import run_demo

    record = read_record(path, drone_id)
    ctx = replay_context(record)
    await run_demo(record.instructions, scenario=record.scenario, seed=record.seed or 0, out=out,
                   agent_name=record.agent, context=ctx)
    replayed = read_record(out / RECORD_NAME)
    deviations, differences = compare_plans(record.planned_legs, replayed.planned_legs, tolerance_m)
    differences += ctx.source.mismatches
    return ReplayReport(str(path), str(out / RECORD_NAME), len(record.planned_legs), len(replayed.planned_legs),
                        deviations, tolerance_m, differences, record.drone_id, record.drone_ids)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("record", type=Path, help=f"a flight record ({RECORD_NAME} of a demo or REST mission)")
    parser.add_argument("--out", type=Path, default=Path("out/replay"),
                        help="where the replay writes its report and its own record")
    parser.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE_M,
                        help=f"largest deviation of a replayed leg from the recorded one [m] (default "
                             f"{DEFAULT_TOLERANCE_M})")
    parser.add_argument("--drone", default=None, metavar="ID",
                        help="the drone to replay of a fleet mission's record (default: its first)")


def run(args: argparse.Namespace) -> int:
    try:
        report = asyncio.run(replay(args.record, args.out, tolerance_m=args.tolerance, drone_id=args.drone))
    except RecordError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print("\n".join(report.lines()))
    (args.out / "replay.json").write_text(json.dumps({**report.__dict__, "reproduced": report.reproduced}, indent=2))
    return 0 if report.reproduced else 3
