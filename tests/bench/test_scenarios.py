"""The scenario benchmark's judges: the visibility oracle (ground-truth ids) and the per-request verdict on
synthetic flown tracks. No flight here: the end-to-end run is the benchmark itself."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from bench.oracle import footprint_distance, oracle_for_targets, oracle_view, view_visibility
from bench.scenarios import Flight, LegTrack, assign_flights, fallback_cause, judge_request
from sim.render import render_ids
from world.camera import fpv_camera, top_camera_for
from world.scene import Arena, Scene, SceneObject

ARENA = Arena(xmin=-1.5, xmax=1.5, ymin=-1.5, ymax=1.5, ceiling=2.5)
DRONE = np.array([0.0, -0.8, 1.0])
NORTH = math.pi / 2  # the drone looks along +y


def _box(oid: str, category: str, x: float, y: float, size=(0.3, 0.3, 0.3), **kw) -> SceneObject:
    return SceneObject(id=oid, category=category, x=x, y=y, size=size, color=(40, 60, 200), **kw)


def _scene(*objects: SceneObject) -> Scene:
    return Scene(kind="arena", seed=0, arena=ARENA, objects=tuple(objects))


def _fpv(scene: Scene, index: int):
    cam = fpv_camera(DRONE, NORTH)
    return view_visibility(scene, cam, index, "fpv", drone_xy=DRONE[:2])


# ---- oracle ---------------------------------------------------------------------------------------------------
def test_target_in_front_is_visible_in_fpv_and_hidden_behind_a_wall_is_not():
    target = _box("blue_box_0", "blue_box", 0.0, 0.6)
    clear = _fpv(_scene(target), 0)
    assert clear.visible_px >= 12 and clear.occluded < 0.05 and clear.good

    wall = _box("shelf_0", "shelf", 0.0, 0.0, size=(1.2, 0.1, 2.0))
    hidden = _fpv(_scene(target, wall), 0)
    assert hidden.full_px == clear.full_px  # same unoccluded projection...
    assert hidden.visible_px == 0 and hidden.occluded == pytest.approx(1.0) and not hidden.good  # ...all hidden


def test_target_outside_the_top_coverage_is_invisible_from_the_top():
    inside, outside = _box("a_0", "blue_box", 0.3, 0.3), _box("b_0", "red_box", 1.35, -0.2)
    scene = _scene(inside, outside)
    top = top_camera_for(scene, 128)
    ids = render_ids(scene, top)
    v_in = view_visibility(scene, top, 0, "top", drone_xy=DRONE[:2], scene_ids=ids)
    v_out = view_visibility(scene, top, 1, "top", drone_xy=DRONE[:2], scene_ids=ids)
    assert v_in.good and v_in.in_frame == pytest.approx(1.0)
    assert v_out.visible_px == 0 and v_out.in_frame == 0.0 and not v_out.good


def test_oracle_prefers_a_clear_near_fpv_view_and_falls_back_to_top_when_fpv_is_blocked():
    target = _box("blue_box_0", "blue_box", 0.0, 0.6)
    wall = _box("shelf_0", "shelf", 0.0, 0.0, size=(1.2, 0.1, 2.0))
    top_cam, fpv_cam = top_camera_for(_scene(target), 128), fpv_camera(DRONE, NORTH)
    (clear,) = oracle_for_targets(_scene(target), top_cam, fpv_cam, DRONE[:2], ["blue_box_0"])
    (blocked,) = oracle_for_targets(_scene(target, wall), top_cam, fpv_cam, DRONE[:2], ["blue_box_0"])
    assert clear.view == "fpv"
    assert blocked.view == "top" and blocked.top.good and not blocked.fpv.good
    # a choice between candidates (landing site) goes to the top view when it sees the target well
    assert oracle_view(clear.top, clear.fpv, selection=True)[0] == "top"


def test_fpv_beyond_the_planner_range_is_not_good():
    far = _box("blue_box_0", "blue_box", 0.0, 0.6, size=(0.6, 0.6, 0.6))
    cam = fpv_camera(DRONE, NORTH)
    v = view_visibility(_scene(far), cam, 0, "fpv", drone_xy=DRONE[:2], fpv_range_m=1.0)
    assert v.visible_px >= 12 and v.distance_m == pytest.approx(1.4) and not v.good


def test_footprint_distance():
    box = _box("a", "blue_box", 0.0, 0.0, size=(0.4, 0.2, 0.3))
    assert footprint_distance(box, (0.0, 0.0)) == 0.0
    assert footprint_distance(box, (0.5, 0.0)) == pytest.approx(0.3, abs=0.01)


# ---- judging --------------------------------------------------------------------------------------------------
A = _box("fire_extinguisher_0", "fire_extinguisher", 1.0, 0.0)
B = _box("blue_box_0", "blue_box", -1.0, 0.5)
PAD = SceneObject(id="landing_site_1", category="landing_site", x=0.6, y=0.4, size=(0.6, 0.6, 0.01), obstacle=False)
SCENE = _scene(A, B, PAD)
GOAL_A = np.array([0.45, 0.0])   # a standoff 0.4 m in front of A
GOAL_B = np.array([-1.0, 0.05])  # a standoff south of B


def _track(index: int, target: str, goal: np.ndarray, *, stop_short_m: float = 0.0, start=(0.0, -1.0)) -> LegTrack:
    start = np.asarray(start, float)
    end = goal + (start - goal) / np.linalg.norm(start - goal) * stop_short_m
    s = np.linspace(0, 1, 50)[:, None]
    return LegTrack(index=index, target=target, view="top", goal_xy=goal, t=np.linspace(0, 5, 50),
                    xy=start + s * (end - start))


def test_all_targets_reached_in_order_succeeds():
    legs = [_track(0, "fire extinguisher", GOAL_A), _track(1, "blue box", GOAL_B, start=GOAL_A)]
    v = judge_request(SCENE, ["fire_extinguisher", "blue_box"], legs)
    assert v.success, v.reasons
    assert [t.object_id for t in v.targets] == ["fire_extinguisher_0", "blue_box_0"]
    assert all(t.reached for t in v.targets) and v.order_ok


def test_wrong_order_fails():
    legs = [_track(0, "blue box", GOAL_B), _track(1, "fire extinguisher", GOAL_A, start=GOAL_B)]
    v = judge_request(SCENE, ["fire_extinguisher", "blue_box"], legs)
    assert not v.success and not v.order_ok and v.success_any_order
    assert all(t.reached for t in v.targets)  # both reached, just in the wrong order
    # an instruction that states no order accepts any order, and still reports the paper's
    v = judge_request(SCENE, ["fire_extinguisher", "blue_box"], legs, ordered=False)
    assert v.success and not v.order_ok


def test_leg_that_stops_short_is_not_reached():
    legs = [_track(0, "fire extinguisher", GOAL_A, stop_short_m=0.4)]
    v = judge_request(SCENE, ["fire_extinguisher"], legs)
    assert not v.success and not v.targets[0].reached and not v.success_any_order
    assert v.targets[0].min_distance_m == pytest.approx(0.4, abs=0.01)


def test_leg_to_the_wrong_object_does_not_count():
    # "reached" its own goal, but the goal stands at the blue box, not the fire extinguisher
    v = judge_request(SCENE, ["fire_extinguisher"], [_track(0, "fire extinguisher", GOAL_B)])
    assert not v.success and v.targets[0].leg is None


def test_legs_to_targets_close_together_are_credited_to_the_target_each_went_to():
    """Two boxes 0.3 m apart; the first leg hovers between them, nearer the second box (it went there), yet within
    the judge's slack of the first one too; the second leg went to the first box. Crediting each target with the
    first serving leg in visit order gave the first box the first leg and left the second box with none; the
    assignment credits each box with its own leg."""
    x, y = _box("white_box_0", "white_box", 0.0, 0.0), _box("green_box_0", "green_box", 0.6, 0.0)
    scene = _scene(x, y)
    to_y, to_x = np.array([0.33, -0.30]), np.array([-0.40, 0.0])
    assert footprint_distance(y, to_y) < footprint_distance(x, to_y) <= footprint_distance(y, to_y) + 0.15
    legs = [_track(0, "green box", to_y), _track(1, "white box", to_x, start=to_y)]
    v = judge_request(scene, ["white_box", "green_box"], legs, ordered=False)
    assert v.success, v.reasons
    assert [(t.object_id, t.leg) for t in v.targets] == [("white_box_0", 1), ("green_box_0", 0)]
    # stated in that order, the same legs are the wrong order, not a missing target
    v = judge_request(scene, ["white_box", "green_box"], legs)
    assert not v.success and not v.order_ok and v.success_any_order


def test_collision_or_failsafe_fails_an_otherwise_good_request():
    legs = [_track(0, "fire extinguisher", GOAL_A)]
    assert judge_request(SCENE, ["fire_extinguisher"], legs).success
    assert not judge_request(SCENE, ["fire_extinguisher"], legs, collided=True).success
    assert "a failsafe ended a flight" in judge_request(SCENE, ["fire_extinguisher"], legs, failsafe=True).reasons


def test_landing_must_end_on_the_expected_pad_on_the_floor():
    legs = [_track(0, "landing site", np.array([0.6, 0.4]))]
    on_pad = np.zeros(13); on_pad[:3] = (0.62, 0.41, 0.02); on_pad[6] = 1.0
    hovering = on_pad.copy(); hovering[2] = 1.0
    beside = on_pad.copy(); beside[:2] = (-0.6, 0.4)
    assert judge_request(SCENE, ["landing_site_1"], legs, land=True, final_state=on_pad).success
    assert not judge_request(SCENE, ["landing_site_1"], legs, land=True, final_state=hovering).success
    assert not judge_request(SCENE, ["landing_site_1"], legs, land=True, final_state=beside).landed_ok


def test_flights_are_assigned_to_legs_in_order_and_replans_stay_with_their_leg():
    def flight(end, x0):
        x = np.zeros((3, 13)); x[:, :2] = np.linspace(x0, end, 3)
        return Flight(wall_start=0.0, waypoints=np.array([[*x0, 1.0], [*end, 1.0]]), t=np.arange(3.0), x=x)

    legs = [LegTrack(0, "fire extinguisher", "top", GOAL_A), LegTrack(1, "blue box", "top", GOAL_B)]
    mid = (0.2, -0.2)
    # leg 0 stalls half-way and is replanned from there; the replan ends at the same goal
    assign_flights(legs, [flight(GOAL_A, (0.0, -1.0)), flight(GOAL_A, mid), flight(GOAL_B, GOAL_A)])
    assert len(legs[0].xy) == 6 and len(legs[1].xy) == 3
    assert np.allclose(legs[1].xy[-1], GOAL_B)


def test_turns_in_place_belong_to_no_leg():
    """A look_towards turn before the mission (a 5 cm path) ends nearer leg 1's goal than leg 0's; counted as a
    flight it would skip leg 0 and leave it 'not flown'."""
    def flight(end, x0):
        x = np.zeros((3, 13)); x[:, :2] = np.linspace(x0, end, 3)
        return Flight(wall_start=0.0, waypoints=np.array([[*x0, 1.0], [*end, 1.0]]), t=np.arange(3.0), x=x)

    start = (-0.6, 0.0)  # nearer GOAL_B than GOAL_A
    turn = flight((start[0] + 0.05, start[1]), start)
    legs = [LegTrack(0, "fire extinguisher", "top", GOAL_A), LegTrack(1, "blue box", "top", GOAL_B)]
    assign_flights(legs, [turn, flight(GOAL_A, start), flight(GOAL_B, GOAL_A)])
    assert len(legs[0].xy) == 3 and np.allclose(legs[0].xy[-1], GOAL_A)
    assert len(legs[1].xy) == 3 and np.allclose(legs[1].xy[-1], GOAL_B)


# ---- CLI ------------------------------------------------------------------------------------------------------
def test_cli_rejects_an_unknown_scenario_file_with_a_message(tmp_path, capsys):
    import argparse

    from bench.scenarios import add_arguments, run

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--file", "no_such_scenario", "--json", str(tmp_path / "s.json")])
    assert run(args) == 2
    assert "no scenario 'no_such_scenario'" in capsys.readouterr().err
    assert not (tmp_path / "s.json").exists()


def test_resume_reuses_checkpointed_trials_and_reports_a_crashed_trial(tmp_path):
    import argparse
    import json

    from bench.scenarios import add_arguments, run

    out = tmp_path / "s.json"
    crashed = {"trial": 0, "seed": 1, "success": False, "requests": [], "wall_s": None, "error": "LinkError: boom"}
    out.with_suffix(".partial.jsonl").write_text(
        json.dumps({"scenario": "scenario2", "agent": "offline", "record": crashed}) + "\n{cut off", encoding="utf-8")
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert run(parser.parse_args(["--file", "scenario2", "--trials", "1", "--json", str(out), "--resume"])) == 0
    report = json.loads(out.read_text())
    s2 = report["scenarios"]["scenario2"]
    assert s2["trials"][0]["error"] == "LinkError: boom" and s2["trials_crashed"] == 1
    assert report["metrics"]["success_rate_scenario2"] == 0.0 and report["paper"]["success_rate_scenario2"] == 0.7
    assert out.with_suffix(".png").stat().st_size > 0
    assert not out.with_suffix(".partial.jsonl").exists()  # a finished run removes its checkpoint


def test_a_betaflight_run_reports_its_vehicle_clock_and_sitl_restarts(tmp_path):
    import argparse
    import json

    from bench.scenarios import add_arguments, run

    out = tmp_path / "s.json"
    rec = {"trial": 0, "seed": 1, "success": False, "requests": [], "wall_s": 61.0, "error": "LinkError: boom",
           "sitl_start_ups": 2}
    out.with_suffix(".partial.jsonl").write_text(
        json.dumps({"scenario": "scenario2", "agent": "offline", "record": rec}) + "\n", encoding="utf-8")
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = ["--file", "scenario2", "--trials", "1", "--json", str(out), "--resume", "--vehicle", "betaflight-sitl"]
    assert run(parser.parse_args(args)) == 0
    report = json.loads(out.read_text())
    assert report["vehicle"] == "betaflight-sitl" and report["clock"] == "wall"
    assert report["metrics"]["sitl_restarts"] == 1 and report["metrics"]["wall_s"] == 61.0


def test_trials_run_side_by_side_in_worker_processes(tmp_path):
    """--workers 2: both trials of scenario 4 run in two spawned processes; the report holds them in trial order
    with the run's wall time and the trials' own."""
    import argparse
    import json

    from bench.scenarios import add_arguments, run

    out = tmp_path / "s.json"
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert run(parser.parse_args(["--file", "scenario4", "--trials", "2", "--workers", "2", "--json", str(out)])) == 0
    report = json.loads(out.read_text())
    trials = report["scenarios"]["scenario4"]["trials"]
    assert [t["trial"] for t in trials] == [0, 1] and all(t["requests"] for t in trials)
    assert report["workers"] == 2
    m = report["metrics"]
    assert m["success_rate_scenario4"] == 1.0 and m["trial_wall_s_sum"] == round(sum(t["wall_s"] for t in trials), 1)


def test_workers_are_refused_where_trials_cannot_share_the_machine(tmp_path, capsys):
    import argparse

    from bench.scenarios import add_arguments, run

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = ["--file", "scenario4", "--workers", "2", "--vehicle", "betaflight-sitl", "--json", str(tmp_path / "s.json")]
    assert run(parser.parse_args(args)) == 2
    assert "--workers" in capsys.readouterr().err and not (tmp_path / "s.json").exists()


def test_random_scenarios_refuse_the_betaflight_vehicle(tmp_path, capsys):
    import argparse

    from bench.scenarios import add_arguments, run

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert run(parser.parse_args(["--random", "2", "--vehicle", "betaflight-sitl", "--json",
                                  str(tmp_path / "r.json")])) == 2
    assert "--random runs on the simulated vehicle only" in capsys.readouterr().err


def test_fallback_causes_are_grouped_by_kind():
    assert fallback_cause("diffusion planner found no valid candidate (decode: the mask does not connect start "
                          "and goal); flying the A* fallback (recorded as a planner failure)") == \
        "diffusion planner found no valid candidate"
    assert fallback_cause("goal is outside the top camera's view; flying the A* fallback") == \
        "goal is outside the top camera's view"
    assert fallback_cause("diffusion path rejected: path passes 0.12 m from an obstacle at (0.1, 0.2); x") == \
        "diffusion path rejected"
    assert fallback_cause(None) == "unknown"


def test_a_hop_to_a_handover_point_belongs_to_the_leg_it_serves():
    """A flight to a handover point ends at no leg goal; it belongs to the leg flown next, not to whichever
    goal its end happens to be nearest."""
    def flight(end, x0):
        x = np.zeros((3, 13)); x[:, :2] = np.linspace(x0, end, 3)
        return Flight(wall_start=0.0, waypoints=np.array([[*x0, 1.0], [*end, 1.0]]), t=np.arange(3.0), x=x)

    legs = [LegTrack(0, "fire extinguisher", "top", GOAL_A), LegTrack(1, "blue box", "top", GOAL_B)]
    handover = (np.asarray(GOAL_A) + 0.5 * (np.asarray(GOAL_B) - np.asarray(GOAL_A)))
    assign_flights(legs, [flight(GOAL_A, (0.0, -1.0)), flight(handover, GOAL_A), flight(GOAL_B, handover)])
    assert len(legs[0].xy) == 3 and len(legs[1].xy) == 6
    assert np.allclose(legs[1].xy[0], GOAL_A) and np.allclose(legs[1].xy[-1], GOAL_B)


def test_a_relay_hop_that_ends_near_a_later_legs_goal_stays_with_its_own_leg():
    """Trial 137: leg 0's first flight went to a relay point 0.18 m from leg 1's goal; credited to leg 1, it
    left leg 0 (reached 4 mm from its goal) judged 'not flown'. A later goal counts once the current leg is over."""
    def flight(end, x0, status="reached"):
        x = np.zeros((3, 13)); x[:, :2] = np.linspace(x0, end, 3)
        return Flight(wall_start=0.0, waypoints=np.array([[*x0, 1.0], [*end, 1.0]]), result=SimpleNamespace(status=status),
                      t=np.arange(3.0), x=x)

    legs = [LegTrack(0, "fire extinguisher", "top", GOAL_A), LegTrack(1, "blue box", "top", GOAL_B)]
    relay = (GOAL_B[0] + 0.15, GOAL_B[1] + 0.1)
    assign_flights(legs, [flight(relay, (0.0, -1.0)), flight(GOAL_A, relay), flight(GOAL_B, GOAL_A)])
    assert len(legs[0].xy) == 6 and np.allclose(legs[0].xy[-1], GOAL_A)
    assert len(legs[1].xy) == 3 and np.allclose(legs[1].xy[-1], GOAL_B)
    # a leg whose flight failed short of its goal is over: the next flight to leg 1's goal is leg 1's
    legs = [LegTrack(0, "fire extinguisher", "top", GOAL_A), LegTrack(1, "blue box", "top", GOAL_B)]
    short = (GOAL_A[0] - 0.8, GOAL_A[1])
    assign_flights(legs, [flight(short, (0.0, -1.0), "failed"), flight(GOAL_B, short)])
    assert len(legs[0].xy) == 3 and np.allclose(legs[0].xy[-1], short)  # judged 'not reached', with its distance
    assert len(legs[1].xy) == 3 and np.allclose(legs[1].xy[-1], GOAL_B)


def test_a_collision_record_says_where_and_with_what():
    """A trial judged 'collision' records where the plant first touched an obstacle and the object nearest there
    (the SITL run's two collisions were otherwise undiagnosable)."""
    from bench.scenarios import _contact_record
    from drone_link.simulated.drones import start_sim_drone
    from sim.scenario import load_scenario

    scene = load_scenario("scenario1").trial(0).scene
    box = scene.object("blue_box_0")
    h = start_sim_drone(scene, (box.x, box.y, 0.15), drone_id="contact", clock="sim")  # inside the box
    try:
        assert h.collided
        rec = _contact_record(scene, h)
    finally:
        h.stop()
    assert rec["nearest_object"] == "blue_box_0" and rec["depth_m"] > 0
    assert rec["position"][:2] == pytest.approx([box.x, box.y], abs=0.01)
