"""Flight records: the MCAP a mission writes (every topic, ROS 2 schemas by their package resource names, read by
mcap_ros2 and by rosbags), a real mission's record and its live stream to a Foxglove WebSocket client, and replay
reproducing the mission's plan from the record."""

from __future__ import annotations

import asyncio
import json
import re
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from drone_link.drone import Telemetry
from drone_link.wire.messages import Mode
from server.flight_record import TOPICS, FlightRecorder, Layout
from server.replay import RecordError, compare_plans, path_deviation, read_record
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
