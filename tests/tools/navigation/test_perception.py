"""Which detections are plausibly the target: look-alikes of a marked kind that motion capture does not track."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def bin_for_a_water_can(detector):
    """A generated scene (random_s0_0060) with a blue bin and no water can: from the drone's start the FPV
    detector reads "water can" on the bin (about 0.38) and "bin" higher on the same box."""
    from sim.random_scenarios import random_scenario
    from tools.simulated import simulated_context

    trial = random_scenario(0, 60).scenario.trial(0)
    assert not any(o.category == "water_can" for o in trial.scene.objects)
    start = (float(trial.drone_start[0]), float(trial.drone_start[1]), 1.0)

    def make(**cfg):
        from tools.context import ToolConfig
        return simulated_context(trial.scene, drone_start=start, drone_yaw=trial.drone_yaw, fly=False,
                                 detector=detector, config=ToolConfig(**cfg))
    return make


def test_a_look_alike_of_a_marked_kind_none_of_which_is_tracked_is_doubted(bin_for_a_water_can):
    from tools.navigation.perception import candidate_doubts, ground_view, look_alike, plausible_candidates

    with bin_for_a_water_can() as c:
        c.observe()
        g = ground_view(c, "water can", "fpv")
        assert g.candidates, "the detector no longer reads a water can on the bin: pick another scene"
        cand = g.candidates[0]
        assert cand.tracked_category is None  # nothing tracked there: the old rule had nothing against it
        other = look_alike(c, cand)
        assert other is not None and other[0] == "bin" and other[1] > cand.score
        doubts = candidate_doubts(c, g.candidates, g.category)
        assert doubts[0] is not None and "bin" in doubts[0] and "tracks no water_can" in doubts[0]
        keep, dropped = plausible_candidates(c, g.candidates, g.category)
        assert cand not in keep and dropped


def test_where_motion_capture_marks_no_objects_the_detector_is_taken_at_its_word(bin_for_a_water_can):
    from tools.navigation.perception import candidate_doubts, ground_view

    with bin_for_a_water_can(marked_kinds=()) as c:
        c.observe()
        g = ground_view(c, "water can", "fpv")
        assert g.candidates and candidate_doubts(c, g.candidates, g.category)[0] is None


def test_plan_mission_refuses_the_look_alike_and_says_what_it_looked_like(bin_for_a_water_can):
    from tools.navigation.planning import plan
    from tools.schemas import LegRequest, PlanMissionInput

    with bin_for_a_water_can() as c:
        c.observe()
        out = plan(c, PlanMissionInput(targets=[LegRequest(target="water can", view="fpv")],
                                       instruction="fly to the water can"))
        assert not out.accepted and "bin" in out.refusal and "try" in out.refusal
