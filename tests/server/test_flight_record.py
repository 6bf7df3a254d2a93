"""Flight records: the MCAP a mission writes (every topic, ROS 2 schemas by their package resource names, read by
mcap_ros2 and by rosbags), a real mission's record and its live stream to a Foxglove WebSocket client, and replay
reproducing the mission's plan from the record."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import re
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from drone_link.drone import FlightResult, FlightStatus, Telemetry
from drone_link.wire.messages import Mode
from server.flight_record import TOPICS, FlightRecorder, Layout, recorder_for
from server.replay import RecordError, ReplayReport, compare_plans, path_deviation, read_record
from server.ros2_msgdefs import MSGDEFS
from tools.schemas import GroundedCandidate, GroundOutput, LegResult, MissionResult, PixelBox, TrajectoryOutput
from world.camera import PinholeCamera
from world.observation import Observation
from world.tracking import TrackedObject

RESOURCE_NAME = re.compile(r"^[a-z][a-z0-9_]*/msg/[A-Z][A-Za-z0-9]*$")
LEG = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.0, 1.0, 1.0]])


SCENE_JSON = json.dumps({"objects": [{"id": "o1", "category": "blue_box", "x": 0.5, "y": -0.5, "size": [0.3, 0.3, 0.4]},
                                     {"id": "o2", "category": "bin", "shape": "cylinder", "x": -0.5, "y": 0.5,
                                      "size": [0.3, 0.3, 0.5]}]})
GEOFENCE = {"xmin": -1.3, "xmax": 1.3, "ymin": -1.3, "ymax": 1.3, "zmin": 0.0, "zmax": 2.2}
def _observation(t: float, seed: int) -> Observation:
    rng = np.random.default_rng(seed)
    top = PinholeCamera.from_fov(64, 48, 90, 70, np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 3.5]))
    fpv = PinholeCamera.from_fov(32, 24, 87, 58, np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]]),
                                 np.array([-1.0, 0.5, 1.0]))
    return Observation(t=t, top_rgb=rng.integers(0, 255, (48, 64, 3), np.uint8),
                       fpv_rgb=rng.integers(0, 255, (24, 32, 3), np.uint8),
                       fpv_depth=rng.uniform(0, 5, (24, 32)).astype(np.float32), top_camera=top, fpv_camera=fpv,
                       drone_position=np.array([-1.0, 0.5, 1.0]), drone_quaternion=np.array([1.0, 0, 0, 0]),
                       drone_yaw=0.0)


def _write(path):
    rec = FlightRecorder(path, instructions=["find the drawer"], agent="offline", scenario="scenario1", seed=0,
                         obstacles_json=SCENE_JSON, geofence=GEOFENCE)
    obs = [_observation(0.5, 0), _observation(2.0, 1)]
    for i in range(5):
        x = np.zeros(13)
        x[0], x[6] = 0.1 * i, 1.0
        rec.drone_state(Telemetry(t=0.5 * i, x=x, mode=Mode.HOVER, seq=i + 1), tool_read=i == 2)
    rec.flight_started(LEG)  # a leg flown: the reference the NMPC tracks, the flown path
    for i in range(5, 12):
        x = np.zeros(13)
        x[:3], x[3], x[6], x[12] = LEG[0] + [0.2 * (i - 5), 0.0, 0.0], 0.4, 1.0, 0.1
        rec.drone_state(Telemetry(t=0.5 * i, x=x, mode=Mode.TRACK, seq=i + 1, leg_id=1, progress=0.2 * (i - 5),
                                  solve_ms=0.61 + i / 100, flags=8 if i == 11 else 2))
    rec.flight_finished()
    for o in obs:
        rec.observation(o)
    rec.tracked_objects(0.5, [TrackedObject(id="drawer_0", category="drawer", x=1.0, y=2.0, z=0.0)])
    box = PixelBox(row_min=1, col_min=2, row_max=11, col_max=22)
    rec.tool_result("ground", {"target": "drawer"}, GroundOutput(observation_id="obs-1", view="top",
                    target="drawer", matched_category="drawer", candidates=[GroundedCandidate(
                        grounding_id="g1", phrase="drawer", category="drawer", score=0.9, box=box,
                        goal_px=box.center, world=(1.0, 2.0, 0.0), tracked_object_id="drawer_0",
                        association_distance_m=0.1)]))
    rec.tool_result("plan_trajectory", {}, TrajectoryOutput(view="top", planner="topview", planner_success=True,
                    path_px=[(0, 0), (1, 1)], path_world=[(0.0, 0.0, 1.0), (1.0, 1.0, 1.0)], length_m=1.41,
                    planning_time_s=0.05))
    rec.tool_result("execute_mission", {}, MissionResult(plan_id="p", success=True, duration_s=1.0, collided=False,
                    message="ok", legs=[LegResult(index=0, target="drawer", view="top", planner="topview",
                                                  status="reached", planner_success=True, replans=0,
                                                  planned_path_world=[(0.0, 0.0, 1.0), (2.0, 0.0, 1.0)])]))
    rec.event("request_finished", {"index": 1, "success": True})
    rec.close()
    return obs


def _decoded(path: Path) -> tuple[object, dict[str, list]]:
    """The summary and every message, decoded by mcap_ros2, by topic (CRCs checked)."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        decoded: dict[str, list] = {}
        for _, channel, _, msg in reader.iter_decoded_messages(log_time_order=False):
            decoded.setdefault(channel.topic, []).append(msg)
    return summary, decoded


def _rosbags_counts(path: Path) -> tuple[dict[str, int], set[str]]:
    """Every message read and deserialised by rosbags, counted by topic; and the type names it saw."""
    counts: dict[str, int] = {}
    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
        return counts, {c.msgtype for c in reader.connections}


def test_every_topic_is_written_valid_and_decodes_as_ros2(tmp_path):
    path = tmp_path / "flight.mcap"
    _write(path)
    summary, decoded = _decoded(path)
    topics = {ch.topic for ch in summary.channels.values()}
    assert set(TOPICS) <= topics and "/tracked/drawer_0" in topics
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {ch.message_encoding for ch in summary.channels.values()} == {"cdr"}
    first = {t: msgs[0] for t, msgs in decoded.items()}
    info = first["/top/camera_info"]
    assert (info.width, info.height) == (64, 48) and info.k[8] == 1.0
    det = first["/drone0/detections"]
    assert det.header.frame_id == "top_camera" and det.detections[0].results[0].hypothesis.class_id == "drawer"
    assert det.detections[0].bbox.size_x == 20.0
    assert [p.pose.position.x for p in first["/drone0/path/preview"].poses] == [0.0, 1.0]
    assert [p.pose.position.x for p in first["/drone0/path/planned"].poses] == [0.0, 2.0]
    assert first["/drone0/fpv/depth"].encoding == "32FC1" and first["/drone0/fpv/depth"].header.frame_id == \
        "drone0/fpv_camera"
    assert first["/tf"].transforms[0].child_frame_id == "drone0/base_link"
    # typed state: odometry with the body-frame twist, diagnostics with the NMPC's solve time and mode
    odom = decoded["/drone0/odom"][-1]
    assert odom.child_frame_id == "drone0/base_link" and odom.twist.twist.linear.x == pytest.approx(0.4)
    assert odom.twist.twist.angular.z == pytest.approx(0.1)
    status = decoded["/drone0/diagnostics"][-1].status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert status.name == "drone0/nmpc" and values["mode"] == "track" and float(values["solve_ms"]) == 0.61 + 0.11
    assert status.level == 1 and "stalled" in status.message  # flags 8: the NMPC reports a stall
    # the reference: the leg's point at each state's progress; the leg itself and the flown path
    refs = [(r.point.x, r.point.y) for r in decoded["/drone0/reference"]]
    assert refs[0] == (0.0, 0.0) and refs[-1] == pytest.approx((1.0, 0.2))
    assert [p.pose.position.y for p in first["/drone0/reference/path"].poses] == [0.0, 0.0, 1.0]
    flown = decoded["/drone0/path/flown"][-1]
    assert len(flown.poses) >= 7 and flown.poses[-1].pose.position.x == pytest.approx(1.2)
    assert [s.data for s in decoded["/drone0/state_reads"]] == [3]
    # the arena as markers: its box, both obstacles (a cube, a cylinder), the geofence
    markers = first["/arena/markers"].markers
    assert [(m.ns, m.type) for m in markers] == [("arena", 5), ("obstacles", 1), ("obstacles", 3), ("geofence", 5)]
    assert markers[1].pose.position.z == pytest.approx(0.2) and markers[1].scale.z == pytest.approx(0.4)
    assert len(markers[3].points) == 24 and max(p.z for p in markers[3].points) == 2.2
    tracked = first["/tracked_objects"].detections[0]
    assert (tracked.id, tracked.results[0].hypothesis.class_id, tracked.bbox.center.position.y) == ("drawer_0",
                                                                                                   "drawer", 2.0)
    assert [m.text for m in first["/tracked_objects/markers"].markers] == ["", "drawer_0"]
    assert json.loads(first["/drone0/events"].data)["kind"] == "tool_result"
    assert first["/drone0/observation/pose"].pose.position.x == -1.0


def test_schemas_are_ros2_types_with_rosbag2s_dependency_text():
    """Every schema is named pkg/msg/Type, and its text (the type, then a MSG: section per dependency) parses, for
    each type ROS 2 Jazzy ships, into Jazzy's own field definitions; vision_msgs (not in Jazzy's core) as 4.x has it."""
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    vision = {"vision_msgs/msg/Detection2D": ["header", "results", "bbox", "id"],
              "vision_msgs/msg/Detection3D": ["header", "results", "bbox", "id"],
              "vision_msgs/msg/BoundingBox2D": ["center", "size_x", "size_y"],
              "vision_msgs/msg/BoundingBox3D": ["center", "size"],
              "vision_msgs/msg/ObjectHypothesisWithPose": ["hypothesis", "pose"],
              "vision_msgs/msg/ObjectHypothesis": ["class_id", "score"], "vision_msgs/msg/Pose2D": ["position", "theta"],
              "vision_msgs/msg/Point2D": ["x", "y"], "vision_msgs/msg/Detection2DArray": ["header", "detections"],
              "vision_msgs/msg/Detection3DArray": ["header", "detections"]}
    checked = set()
    for name, text in MSGDEFS.items():
        assert RESOURCE_NAME.match(name), name
        own, *deps = text.split("=" * 80 + "\n")
        sections = [(name, own)] + [(d.split("\n", 1)[0].removeprefix("MSG: "), d.split("\n", 1)[1]) for d in deps]
        dep_names = [n for n, _ in sections[1:]]
        assert len(dep_names) == len(set(dep_names)), f"{name}: a dependency twice"
        for short, body in sections:
            pkg, _, typ = short.rpartition("/")
            full = short if "/msg/" in short else f"{pkg}/msg/{typ}"
            for tname, (_, fields) in get_types_from_msg(body, full).items():
                if tname in jazzy.fielddefs:
                    assert fields == jazzy.fielddefs[tname][1], tname
                else:
                    assert [f[0] for f in fields] == vision[tname], tname
                checked.add(tname)
    assert {"nav_msgs/msg/Odometry", "visualization_msgs/msg/Marker", "diagnostic_msgs/msg/DiagnosticStatus",
            "builtin_interfaces/msg/Time"} <= checked


def test_the_per_state_encoders_write_mcap_ros2s_bytes():
    """The hand-written CDR of the per-state messages is byte for byte what mcap_ros2 encodes from the dicts."""
    from mcap_ros2._dynamic import serialize_dynamic

    import server.flight_record as fr

    def enc(schema: str, msg: dict) -> bytes:
        return serialize_dynamic(schema, MSGDEFS[schema])[schema](msg)

    x = np.array([0.3, -1.2, 1.1, 0.5, -0.2, 0.05, *(np.array([0.9, 0.1, -0.2, 0.37]) / np.linalg.norm(
        [0.9, 0.1, -0.2, 0.37])), 0.1, -0.3, 0.02])
    st = Telemetry(t=12.3456789, x=x, mode=Mode.COAST, seq=77, flags=16 | 2, leg_id=3, progress=1.25, solve_ms=0.734,
                   escapes=1, ref_seq=70, ref_stamp=12.3)
    q = x[6:10]
    assert fr.cdr_pose_stamped(st.t, "world", x[:3], q) == enc("geometry_msgs/msg/PoseStamped", {
        "header": fr.header(st.t, "world"), "pose": fr.pose_msg(x[:3], q)})
    assert fr.cdr_point_stamped(st.t, "world", x[:3]) == enc("geometry_msgs/msg/PointStamped", {
        "header": fr.header(st.t, "world"), "point": fr._vec(x[:3])})
    assert fr.cdr_odometry(st.t, x, "d/base_link") == enc("nav_msgs/msg/Odometry", fr.odometry_msg(st.t, x,
                                                                                                   "d/base_link"))
    assert fr.cdr_tf([(st.t, "world", "d/base_link", x[:3], q), (1.0, "world", "cam", x[3:6], q)]) == enc(
        "tf2_msgs/msg/TFMessage", {"transforms": [fr._transform(st.t, "world", "d/base_link", x[:3], q),
                                                  fr._transform(1.0, "world", "cam", x[3:6], q)]})
    assert fr.cdr_diagnostics(st, "d/nmpc", "d") == enc("diagnostic_msgs/msg/DiagnosticArray",
                                                         fr.diagnostics_msg(st, "d/nmpc", "d"))
    assert fr.cdr_path(2.5, LEG) == enc("nav_msgs/msg/Path", fr.path_msg(2.5, LEG))
    # the body-frame velocity is the world one rotated back
    from scipy.spatial.transform import Rotation

    np.testing.assert_allclose(fr.body_velocity(x), Rotation.from_quat([*q[1:], q[0]]).inv().apply(x[3:6]),
                               atol=1e-15)


def test_rosbags_and_mcap_ros2_read_every_message(tmp_path):
    path = tmp_path / "flight.mcap"
    _write(path)
    summary, decoded = _decoded(path)
    counts, types = _rosbags_counts(path)
    assert counts == {t: len(m) for t, m in decoded.items()}
    assert sum(counts.values()) == summary.statistics.message_count
    assert all(RESOURCE_NAME.match(t) for t in types)


def test_read_record_gives_back_what_was_seen(tmp_path):
    path = tmp_path / "flight.mcap"
    written = _write(path)
    rec = read_record(path)
    assert rec.instructions == ["find the drawer"] and rec.scenario == "scenario1" and rec.seed == 0
    assert rec.drone_id == "drone0"
    assert len(rec.observations) == 2 and [s.seq for s in rec.states] == list(range(1, 13))
    assert rec.state_reads == [3]
    last = rec.states[-1]  # put back together from odometry and diagnostics, exactly
    assert last.mode is Mode.TRACK and last.t == 5.5 and last.progress == 0.2 * 6 and last.solve_ms == 0.61 + 0.11
    assert last.flags == 8 and last.leg_id == 1
    np.testing.assert_allclose(last.x[3:6], [0.4, 0.0, 0.0], atol=1e-15)
    np.testing.assert_array_equal(last.x[:3], LEG[0] + [0.2 * 6, 0.0, 0.0])
    for a, b in zip(written, rec.observations, strict=True):
        assert a.t == pytest.approx(b.t, abs=1e-9)
        np.testing.assert_array_equal(a.top_rgb, b.top_rgb)
        np.testing.assert_array_equal(a.fpv_depth, b.fpv_depth)
        np.testing.assert_array_equal(a.drone_position, b.drone_position)
        for ca, cb in ((a.top_camera, b.top_camera), (a.fpv_camera, b.fpv_camera)):
            np.testing.assert_allclose(ca.K, cb.K)
            np.testing.assert_allclose(ca.R_wc, cb.R_wc, atol=1e-12)
            np.testing.assert_allclose(ca.t_wc, cb.t_wc)
    assert rec.tracked[0][1][0].category == "drawer" and rec.tracked[0][1][0].y == 2.0
    assert len(rec.planned_legs) == 1  # the flown leg, not the preview


def test_bad_records_are_refused_clearly(tmp_path):
    with pytest.raises(RecordError, match="no flight record"):
        read_record(tmp_path / "missing.mcap")
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordError, match="not a readable MCAP"):
        read_record(tmp_path / "junk.mcap")
    from mcap.writer import Writer

    with open(tmp_path / "old.mcap", "wb") as f:  # an earlier layout: untyped /drone/state JSON, no 'layout'
        w = Writer(f)
        w.start(profile="ros2")
        w.add_metadata("mission", {"instructions": "[]", "agent": "offline"})
        w.finish()
    with pytest.raises(RecordError, match="earlier version"):
        read_record(tmp_path / "old.mcap")


def test_plan_comparison():
    a = np.array([[0.0, 0, 1], [1, 0, 1], [2, 0, 1]])
    assert path_deviation(a, a + [0, 0.02, 0]) == pytest.approx(0.02)
    devs, diffs = compare_plans([a, a], [a + [0, 0.01, 0], a + [0, 0.2, 0]], 0.05)
    assert devs == pytest.approx([0.01, 0.2]) and len(diffs) == 1 and "leg 2" in diffs[0]
    assert "2 legs were planned in the record, 1" in compare_plans([a, a], [a], 0.05)[1][0]


# ---- a fleet's record: every drone of a mission in one file -----------------------------------------------------

FLEET = ("drone0", "drone1")
# the channels of one drone of the fleet record below (no preview: that drone's tool results plan none)
PER_DRONE_ROLES = ("fpv_image", "fpv_depth", "fpv_info", "pose", "odom", "diagnostics", "reference",
                   "reference_path", "flown", "observation_pose", "events")
SHARED_TOPICS = {"/top/image/compressed": "sensor_msgs/msg/CompressedImage",
                 "/top/camera_info": "sensor_msgs/msg/CameraInfo", "/tf": "tf2_msgs/msg/TFMessage",
                 "/arena/markers": "visualization_msgs/msg/MarkerArray",
                 "/tracked_objects": "vision_msgs/msg/Detection3DArray",
                 "/tracked_objects/markers": "visualization_msgs/msg/MarkerArray", "/events": "std_msgs/msg/String"}


def _telemetry(i: int, x0: float, mode: Mode = Mode.HOVER, **kw) -> Telemetry:
    x = np.zeros(13)
    x[0], x[2], x[6] = x0 + 0.1 * i, 1.0, 1.0
    return Telemetry(t=0.5 * i, x=x, mode=mode, seq=i + 1, **kw)


class _ScriptedDrone:
    """A drone that hovers at ``x0`` and flies a leg as a few scripted tracking states."""

    def __init__(self, drone_id: str, x0: float) -> None:
        self.drone_id, self.x0, self.i = drone_id, x0, 0

    def state(self) -> Telemetry:
        self.i += 1
        return _telemetry(self.i, self.x0)

    def fly_path(self, waypoints, *, timeout_s, monitor=None, on_state=None) -> FlightResult:
        for _ in range(4):
            self.i += 1
            on_state(_telemetry(self.i, self.x0, Mode.TRACK, leg_id=1, progress=0.1 * self.i))
        return FlightResult(status=FlightStatus.REACHED, t=np.zeros(0), states=np.zeros((0, 13)), events=[],
                            collided=False, replans=0, reason="at the goal")


class _ScriptedSource:
    """Observations seeded per drone (so a test tells them apart), at the drone's position; one tracked object."""

    def __init__(self, seed: int, x0: float) -> None:
        self.seed, self.x0, self.n = seed, x0, 0

    def observe(self, drone_state, t: float) -> Observation:
        self.n += 1
        return dataclasses.replace(_observation(t, 10 * self.seed + self.n),
                                   drone_position=np.array([self.x0, 0.0, 1.0]))

    def tracked_objects(self, t: float) -> list[TrackedObject]:
        return [TrackedObject(id="drawer_0", category="drawer", x=1.0, y=2.0, z=0.0)]


def _fleet_contexts() -> list[SimpleNamespace]:
    from world.scene import Scene

    scene = Scene.model_validate_json(SCENE_JSON)
    return [SimpleNamespace(drone=_ScriptedDrone(d, float(i)), source=_ScriptedSource(i, float(i)),
                            obstacle_map=SimpleNamespace(surveyed_scene=scene), config=None)
            for i, d in enumerate(FLEET)]


def _write_fleet(path: Path) -> dict[str, list[Observation]]:
    """A two-drone mission through the recorder's hooks as the server uses them: ``recorder_for`` of both
    contexts, ``attach`` of each, the drones' states, a flight, observations (interleaved), tool results naming
    their drone, the mission's events, one ``close``."""
    contexts = _fleet_contexts()
    rec = recorder_for(contexts, path, instructions=["both drones to the drawer"], agent="offline",
                       scenario="scenario1", seed=0)
    attached = [rec.attach(c) for c in contexts]
    rec.event("request_started", {"index": 1})
    seen: dict[str, list[Observation]] = {d: [] for d in FLEET}
    for k in range(2):
        for c in contexts:  # one drone's observation, then the other's
            st = c.drone.state()
            seen[c.drone.drone_id].append(c.source.observe(st, st.t + 0.01 * k))
            c.source.tracked_objects(st.t)
    for c in contexts:
        c.drone.fly_path(LEG, timeout_s=10.0)
    box = PixelBox(row_min=1, col_min=2, row_max=11, col_max=22)
    rec.tool_result("ground", {"target": "drawer"}, GroundOutput(
        observation_id="obs-1", view="fpv", target="drawer", matched_category="drawer", candidates=[
            GroundedCandidate(grounding_id="g1", phrase="drawer", category="drawer", score=0.9, box=box,
                              goal_px=box.center, world=(1.0, 2.0, 0.0), tracked_object_id="drawer_0",
                              association_distance_m=0.1)]), drone_id="drone0")
    rec.tool_result("execute_mission", {}, MissionResult(
        plan_id="p", success=True, duration_s=1.0, collided=False, message="ok", legs=[LegResult(
            index=0, target="drawer", view="top", planner="topview", status="reached", planner_success=True,
            replans=0, planned_path_world=[(1.0, 0.0, 1.0), (2.0, 0.0, 1.0)])]), drone_id="drone1")
    rec.tool_result("get_drone_state", {}, None, "Busy: no drone named")  # no drone: the mission's event
    rec.event("request_finished", {"index": 1, "success": True})
    for a in attached:
        a.detach()
    rec.close()
    return seen


def test_a_fleet_record_holds_every_drone_under_its_namespace(tmp_path):
    path = tmp_path / "flight.mcap"
    _write_fleet(path)
    summary, decoded = _decoded(path)
    counts, types = _rosbags_counts(path)
    assert counts == {t: len(m) for t, m in decoded.items()}  # both readers, every message
    assert sum(counts.values()) == summary.statistics.message_count and all(RESOURCE_NAME.match(t) for t in types)
    channels = [ch.topic for ch in summary.channels.values()]
    assert len(channels) == len(set(channels))  # each shared channel once
    schema_of = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    for drone in FLEET:
        lay = Layout(drone)
        for role in PER_DRONE_ROLES:
            assert schema_of[lay.topic(role)] == lay.schema(role), role
        assert len(decoded[lay.topic("fpv_image")]) == len(decoded[lay.topic("observation_pose")]) == 2
        assert len(decoded[lay.topic("pose")]) == len(decoded[lay.topic("odom")]) == 2 + 4
        assert decoded[lay.topic("diagnostics")][0].status[0].name == f"{drone}/nmpc"
        assert len(decoded[lay.topic("reference")]) == 4 and len(decoded[lay.topic("reference_path")]) == 1
        assert decoded[lay.topic("fpv_depth")][0].header.frame_id == f"{drone}/fpv_camera"
    for topic, schema in SHARED_TOPICS.items():
        assert schema_of[topic] == schema, topic
    own = {d: {t.removeprefix(f"/{d}") for t in schema_of if t.startswith(f"/{d}/")} for d in FLEET}
    assert own["drone0"] - {"/detections"} == own["drone1"] - {"/path/planned"}  # the same channels, each its own
    assert len(decoded["/top/image/compressed"]) == 4 and len(decoded["/arena/markers"]) == 1
    assert {m.transforms[0].child_frame_id for m in decoded["/tf"]} >= {"drone0/base_link", "drone1/base_link"}
    # each drone's tool results on its own channels, naming it; the mission's events once, on /events
    assert decoded["/drone0/detections"][0].header.frame_id == "drone0/fpv_camera"
    assert [p.pose.position.x for p in decoded["/drone1/path/planned"][0].poses] == [1.0, 2.0]
    assert "/drone0/path/planned" not in decoded and "/drone1/detections" not in decoded
    events = {t: [json.loads(m.data) for m in decoded[t]] for t in ("/events", "/drone0/events", "/drone1/events")}
    assert [(e["kind"], e["drone_id"]) for e in events["/events"]] == [
        ("request_started", None), ("tool_result", None), ("request_finished", None)]
    assert [(e["kind"], e["drone_id"]) for e in events["/drone1/events"]] == [("flight", "drone1"),
                                                                              ("tool_result", "drone1")]
    assert events["/drone0/events"][-1]["data"]["name"] == "ground"
    with open(path, "rb") as f:
        meta = next(m.metadata for m in make_reader(f).iter_metadata() if m.name == "mission")
    assert json.loads(meta["drone_ids"]) == list(FLEET) and "drone_id" not in meta


def test_replay_reads_one_drone_of_a_fleet_record(tmp_path):
    path = tmp_path / "flight.mcap"
    seen = _write_fleet(path)
    lead = read_record(path)
    assert (lead.drone_id, lead.drone_ids) == ("drone0", list(FLEET))
    for drone in FLEET:
        rec = read_record(path, drone)
        assert rec.drone_id == drone and rec.instructions == ["both drones to the drawer"]
        assert [s.seq for s in rec.states] == list(range(2, 8)) and rec.states[0].p[0] == pytest.approx(
            FLEET.index(drone) + 0.1)
        # the observations interleaved with the other drone's: each put back together from its own parts
        assert len(rec.observations) == 2
        for a, b in zip(seen[drone], rec.observations, strict=True):
            np.testing.assert_array_equal(a.top_rgb, b.top_rgb)
            np.testing.assert_array_equal(a.fpv_rgb, b.fpv_rgb)
            np.testing.assert_array_equal(a.drone_position, b.drone_position)
            assert b.mocap is None
    assert len(read_record(path, "drone1").planned_legs) == 1 and not read_record(path, "drone0").planned_legs
    with pytest.raises(RecordError, match="holds drones drone0, drone1, not 'drone9'"):
        read_record(path, "drone9")
    report = ReplayReport(str(path), "replayed.mcap", 1, 1, [0.0], 0.05, [], "drone1", list(FLEET))
    assert "drone:    drone1 (the record holds drone0, drone1; --drone picks another)" in report.lines()
    assert not any(line.startswith("drone:") for line in dataclasses.replace(report, drone_ids=["drone1"]).lines())


def test_a_fleet_drone_replays_its_share_of_a_split_request(tmp_path):
    """A split request's assignment is in the record's events: each drone replays its own share of it."""
    path = tmp_path / "flight.mcap"
    contexts = _fleet_contexts()
    rec = recorder_for(contexts, path, instructions=["find the blue box, the drawer and the black box"],
                       agent="offline")
    attached = [rec.attach(c) for c in contexts]
    rec.event("fleet_assignment", {"shares": {"drone0": ["blue box", "drawer"], "drone1": ["black box"]},
                                   "located": {}})
    for a in attached:
        a.detach()
    rec.close()
    assert read_record(path, "drone0").instructions == ["find the blue box and the drawer"]
    assert read_record(path, "drone1").instructions == ["find the black box"]


def test_a_one_drone_record_names_its_drone_both_ways(tmp_path):
    path = tmp_path / "flight.mcap"
    _write(path)
    with open(path, "rb") as f:
        meta = next(m.metadata for m in make_reader(f).iter_metadata() if m.name == "mission")
    assert meta["drone_id"] == "drone0" and json.loads(meta["drone_ids"]) == ["drone0"]
    assert read_record(path).drone_ids == ["drone0"]
    with pytest.raises(RecordError, match="holds drone drone0, not 'drone1'"):
        read_record(path, "drone1")


def test_a_fleet_record_takes_in_the_drones_it_meets(tmp_path):
    """Contexts without a drone (the server's fake tools) name none up front: the drones their runtimes' tool
    results name join the record, and so does an attached context's drone it did not know."""
    with pytest.raises(ValueError, match="share a namespace"):
        FlightRecorder(tmp_path / "a.mcap", instructions=[], agent="offline", drone_ids=["drone-1", "drone_1"])
    path = tmp_path / "flight.mcap"
    contexts = [SimpleNamespace(), SimpleNamespace()]
    rec = recorder_for(contexts, path, instructions=["x"], agent="offline")
    for c in contexts:
        rec.attach(c).detach()
    assert rec.fleet and rec.drone_ids == []
    rec.tool_result("get_drone_state", {}, None, "Busy: x", drone_id="drone1")
    rec.tool_result("plan_trajectory", {}, TrajectoryOutput(view="top", planner="topview", planner_success=True,
                    path_px=[(0, 0), (1, 1)], path_world=[(0.0, 0.0, 1.0), (1.0, 1.0, 1.0)], length_m=1.41,
                    planning_time_s=0.05), drone_id="drone0")
    stranger = SimpleNamespace(drone=_ScriptedDrone("drone7", 0.0), source=None)
    att = rec.attach(stranger)
    stranger.drone.state()
    att.detach()
    with pytest.raises(ValueError, match="needs its drone"):
        rec.attach(SimpleNamespace(source=_ScriptedSource(0, 0.0)))
    rec.close()
    rec.close()  # once is enough; twice does no harm
    assert rec.errors == 0
    _, decoded = _decoded(path)
    assert json.loads(decoded["/drone1/events"][0].data)["drone_id"] == "drone1"
    assert len(decoded["/drone0/path/preview"]) == 1 and len(decoded["/drone7/pose"]) == 1
    with open(path, "rb") as f:
        meta = next(m.metadata for m in make_reader(f).iter_metadata() if m.name == "mission")
    assert json.loads(meta["drone_ids"]) == ["drone1", "drone0", "drone7"]
    assert read_record(path, "drone7").states[0].seq == 2


@pytest.mark.timeout(300)
def test_a_simulated_fleet_mission_records_into_one_file(tmp_path):
    """The server's way: a ToolRuntime per drone of ``simulated_fleet``, each ``recording(recorder, close=False)``
    into one ``recorder_for`` of all contexts, the real tools observing, the record closed once."""
    import contextlib

    from server.tool_runtime import ToolRuntime
    from tools.registry import TOOLS
    from tools.simulated import simulated_fleet
    from world.scene import Scene

    scene = Scene.model_validate_json(SCENE_JSON)
    fleet = simulated_fleet(scene, {"drone0": (-1.0, -1.0, 0.0), "drone1": (1.0, -1.0, 0.0)}, processes=False)
    runtimes = [ToolRuntime(TOOLS, ctx, drone_id=d) for d, ctx in fleet.contexts.items()]
    path = tmp_path / "flight.mcap"
    rec = recorder_for([r.context for r in runtimes], path, instructions=["look around"], agent="offline")

    async def mission() -> None:
        for r in runtimes:
            await r.call("observe", {"hover_first": False})
            await r.call("get_drone_state", {})

    try:
        with contextlib.ExitStack() as recording:
            for r in runtimes:
                recording.enter_context(r.recording(rec, close=False))
            asyncio.run(mission())
        rec.close()
    finally:
        for r in runtimes:
            r.close()
        next(iter(fleet.contexts.values())).close()
    assert rec.errors == 0
    _, decoded = _decoded(path)
    counts, _ = _rosbags_counts(path)
    assert counts == {t: len(m) for t, m in decoded.items()}
    for drone, x in (("drone0", -1.0), ("drone1", 1.0)):
        assert len(decoded[f"/{drone}/fpv/image/compressed"]) == 1 and decoded[f"/{drone}/state_reads"]
        assert decoded[f"/{drone}/observation/pose"][0].pose.position.x == pytest.approx(x, abs=0.05)
        assert [json.loads(e.data)["data"]["name"] for e in decoded[f"/{drone}/events"]] == ["observe",
                                                                                            "get_drone_state"]
        assert read_record(path, drone).observations[0].drone_position[0] == pytest.approx(x, abs=0.05)
    assert len(decoded["/top/image/compressed"]) == 2 and len(decoded["/arena/markers"]) == 1


# ---- one real mission: its record, its live stream, its replay ---------------------------------------------------

LIVE_TOPICS = ["/drone0/pose", "/drone0/path/flown", "/drone0/reference/path", "/top/image/compressed",
               "/drone0/fpv/image/compressed", "/arena/markers"]


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    """``demo`` (offline agent, detector, diffusion planners, zenoh link, NMPC, simulated vehicle) with the live
    Foxglove server up and a foxglove.websocket.v1 client subscribed while the mission flies."""
    from server.demo import run_demo
    from server.foxglove_live import FoxgloveLive
    from tests.server.foxglove_client import FoxgloveClient

    out = tmp_path_factory.mktemp("mission") / "demo"
    with FoxgloveLive(port=0) as live:
        client = FoxgloveClient(live.url, LIVE_TOPICS)
        deadline = time.monotonic() + 10
        while not all(live.subscribers(t) for t in LIVE_TOPICS) and time.monotonic() < deadline:
            time.sleep(0.02)  # subscribed at the server, not only asked for
        try:
            summaries = asyncio.run(run_demo(["find the drawer"], scenario="scenario1", seed=0, out=out,
                                             agent_name="offline"))
        finally:
            client.drain()
            client.close()
    return {"out": out, "summaries": summaries, "client": client}


@pytest.mark.timeout(600)  # a whole mission: about 20 s here unloaded, several times that under load
def test_the_demo_record_reads_in_rosbags_and_mcap_ros2(mission):
    path = mission["out"] / "flight.mcap"
    assert mission["summaries"][0]["success"]
    summary, decoded = _decoded(path)
    counts, types = _rosbags_counts(path)
    assert counts == {t: len(m) for t, m in decoded.items()}  # every message, both readers
    assert sum(counts.values()) == summary.statistics.message_count > 1000
    assert all(RESOURCE_NAME.match(s.name) for s in summary.schemas.values())
    assert all(RESOURCE_NAME.match(t) for t in types)
    assert set(TOPICS) - {"/drone0/path/preview"} <= set(counts)  # this mission plans no preview
    assert len(decoded["/drone0/odom"]) == len(decoded["/drone0/diagnostics"]) == len(decoded["/drone0/pose"])
    solve_ms = [float(kv.value) for d in decoded["/drone0/diagnostics"] for kv in d.status[0].values
                if kv.key == "solve_ms"]
    assert max(solve_ms) > 0.0  # the NMPC's solve times reach the record
    assert decoded["/drone0/reference"] and len(decoded["/drone0/path/flown"][-1].poses) > 10


@pytest.mark.timeout(600)
def test_a_foxglove_client_watches_the_mission_live(mission):
    client = mission["client"]
    assert not client.errors and client.negotiated == "foxglove.websocket.v1"
    assert client.server_info["name"] == "AgenticDiffusion"
    record = _decoded(mission["out"] / "flight.mcap")[1]
    for topic in LIVE_TOPICS:
        assert client.messages[topic], f"nothing live on {topic}"
        assert client.channels[topic]["schemaName"] == Layout().channels()[
            next(r for r, (t, _) in Layout().channels().items() if t == topic)][1]
    # the live stream carries the record's messages: the poses (a slow client may lose some: the server drops
    # the oldest rather than fall behind), the same images
    assert len(client.messages["/drone0/pose"]) >= 0.9 * len(record["/drone0/pose"])
    # (each decoder makes classes of its own: compare the values)
    assert repr(client.messages["/drone0/pose"][-1]) == repr(record["/drone0/pose"][-1])
    assert [bytes(m.data) for m in client.messages["/top/image/compressed"]] == [
        bytes(m.data) for m in record["/top/image/compressed"]]
    assert client.messages["/drone0/fpv/image/compressed"][0].format == "png"
    assert repr(client.messages["/drone0/path/flown"][-1]) == repr(record["/drone0/path/flown"][-1])


@pytest.mark.timeout(600)  # the replay of a whole mission
def test_a_mission_record_replays_to_the_same_plan(mission, tmp_path):
    """Replay re-runs the ground side on the record alone and plans the same legs."""
    from server.replay import replay

    out = mission["out"]
    record = read_record(out / "flight.mcap")
    assert record.planned_legs and record.observations and set(TOPICS) - {"/drone0/path/preview"} <= record.topics
    report = asyncio.run(replay(out / "flight.mcap", tmp_path / "replay"))
    assert report.legs_replayed == report.legs_recorded == len(record.planned_legs)
    assert report.reproduced, report.lines()
    assert max(report.deviations_m) <= report.tolerance_m
    assert read_record(tmp_path / "replay" / "flight.mcap").drone_id == "drone0"
