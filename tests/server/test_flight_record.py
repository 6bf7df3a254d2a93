"""Flight records: the MCAP a mission writes (every topic, ROS 2 decoding, CRCs), and replay reproducing a
mission's plan from a record written in the test."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from drone_link.ground import DroneState as LinkState
from drone_link.messages import Mode
from server.flight_record import TOPICS, FlightRecorder
from server.replay import RecordError, compare_plans, path_deviation, read_record
from tools.schemas import GroundedCandidate, GroundOutput, LegResult, MissionResult, PixelBox, TrajectoryOutput
from world.camera import PinholeCamera
from world.observation import Observation
from world.tracking import TrackedObject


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
                         obstacles_json='{"objects": []}')
    obs = [_observation(0.5, 0), _observation(2.0, 1)]
    for i in range(5):
        x = np.zeros(13)
        x[0], x[6] = 0.1 * i, 1.0
        rec.drone_state(LinkState(t=0.5 * i, x=x, mode=Mode.HOVER, seq=i + 1), tool_read=i == 2)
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


def test_every_topic_is_written_valid_and_decodes_as_ros2(tmp_path):
    path = tmp_path / "flight.mcap"
    _write(path)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        topics = {ch.topic for ch in summary.channels.values()}
        assert set(TOPICS) <= topics and "/tracked/drawer_0" in topics
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        decoded = {}
        for _, channel, _, msg in reader.iter_decoded_messages():
            decoded.setdefault(channel.topic, msg)
    info = decoded["/top/camera_info"]
    assert (info.width, info.height) == (64, 48) and info.k[8] == 1.0
    assert decoded["/detections"].detections[0].results[0].hypothesis.class_id == "drawer"
    assert decoded["/detections"].detections[0].bbox.size_x == 20.0
    assert [p.pose.position.x for p in decoded["/plan/preview"].poses] == [0.0, 1.0]
    assert [p.pose.position.x for p in decoded["/plan/legs"].poses] == [0.0, 2.0]
    assert decoded["/fpv/depth"].encoding == "32FC1"
    assert decoded["/tf"].transforms[0].child_frame_id == "base_link"


def test_read_record_gives_back_what_was_seen(tmp_path):
    path = tmp_path / "flight.mcap"
    written = _write(path)
    rec = read_record(path)
    assert rec.instructions == ["find the drawer"] and rec.scenario == "scenario1" and rec.seed == 0
    assert len(rec.observations) == 2 and [s.seq for s in rec.states] == [1, 2, 3, 4, 5]
    assert rec.state_reads == [3]
    for a, b in zip(written, rec.observations, strict=True):
        np.testing.assert_array_equal(a.top_rgb, b.top_rgb)
        np.testing.assert_array_equal(a.fpv_depth, b.fpv_depth)
        for ca, cb in ((a.top_camera, b.top_camera), (a.fpv_camera, b.fpv_camera)):
            np.testing.assert_allclose(ca.K, cb.K)
            np.testing.assert_allclose(ca.R_wc, cb.R_wc, atol=1e-12)
            np.testing.assert_allclose(ca.t_wc, cb.t_wc)
    assert rec.tracked[0][1][0].category == "drawer" and len(rec.planned_legs) == 1  # the flown leg, not the preview


def test_bad_records_are_refused_clearly(tmp_path):
    with pytest.raises(RecordError, match="no flight record"):
        read_record(tmp_path / "missing.mcap")
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordError, match="not a readable MCAP"):
        read_record(tmp_path / "junk.mcap")


def test_plan_comparison():
    a = np.array([[0.0, 0, 1], [1, 0, 1], [2, 0, 1]])
    assert path_deviation(a, a + [0, 0.02, 0]) == pytest.approx(0.02)
    devs, diffs = compare_plans([a, a], [a + [0, 0.01, 0], a + [0, 0.2, 0]], 0.05)
    assert devs == pytest.approx([0.01, 0.2]) and len(diffs) == 1 and "leg 2" in diffs[0]
    assert "2 legs were planned in the record, 1" in compare_plans([a, a], [a], 0.05)[1][0]


@pytest.mark.timeout(600)  # a whole mission and its replay: about a minute here unloaded, several under load
def test_a_mission_record_replays_to_the_same_plan(tmp_path):
    """A real mission in the simulator (offline agent, detector, diffusion planners, zenoh link, NMPC) writes a
    record; replay re-runs the ground side on it alone and plans the same legs."""
    from server.demo import run_demo
    from server.replay import replay

    out = tmp_path / "demo"
    summaries = asyncio.run(run_demo(["find the drawer"], scenario="scenario1", seed=0, out=out,
                                     agent_name="offline"))
    assert summaries[0]["success"]
    record = read_record(out / "flight.mcap")
    assert record.planned_legs and record.observations and set(TOPICS) <= record.topics
    report = asyncio.run(replay(out / "flight.mcap", tmp_path / "replay"))
    assert report.legs_replayed == report.legs_recorded == len(record.planned_legs)
    assert report.reproduced, report.lines()
    assert max(report.deviations_m) <= report.tolerance_m
