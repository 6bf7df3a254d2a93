"""``bench scenarios --random``: the refusal judge on synthetic records, and one generated trial end to end."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from bench.scenarios import LegTrack, RequestVerdict, TargetVerdict, add_arguments, judge_absent, run


def _verdict(*legs: int) -> RequestVerdict:
    return RequestVerdict(success=True, reasons=[], order_ok=True, landed_ok=None,
                          targets=[TargetVerdict(target=f"t{i}", leg=i, reached=True) for i in legs])


def test_a_refusal_that_names_the_absent_target_and_advises_is_correct():
    v = _verdict()
    reply = "I could not find heater in either view. Try another name for it."
    assert judge_absent(v, ["heater"], reply, []) and v.success


def test_a_refusal_without_advice_or_without_the_name_fails():
    v = _verdict()
    assert not judge_absent(v, ["heater"], "I could not find it.", [])
    assert not v.success and "refusal gives no advice" in v.reasons
    assert any("'heater' was not found" in r for r in v.reasons)


def test_a_leg_flown_for_an_absent_target_fails_even_with_a_good_reply():
    v = _verdict(0)
    legs = [LegTrack(0, "blue box", "top", np.zeros(2)), LegTrack(1, "heater", "top", np.ones(2))]
    assert not judge_absent(v, ["heater"], "heater: not found; try a synonym", legs)
    assert not v.success and v.reasons[0].startswith("planned a leg")


def test_one_generated_trial_runs_end_to_end_with_category_tables(tmp_path):
    out = tmp_path / "r.json"
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert run(parser.parse_args(["--random", "1", "--seed", "0", "--json", str(out)])) == 0
    report = json.loads(out.read_text())
    (trial,) = report["trials"]
    assert trial["requests"], trial.get("error")  # it ran, rather than crashing
    m = report["metrics"]
    assert m["random_trials"] == 1 and m["random_success_rate"] == float(trial["success"])
    assert m[f"random_success_rate_wording_{trial['wording']}"] == float(trial["success"])
    assert set(report["categories"]["target_kind"]) == set(trial["target_kinds"])
    assert out.with_suffix(".png").stat().st_size > 0


def test_failures_a_wall_clock_limit_ended_are_counted_apart():
    from bench.random_scenarios import ended_by_wall_clock

    def rec(success, reply="", reasons=(), error=None):
        return {"success": success, "error": error, "requests": [{"reply": reply, "reasons": list(reasons)}]}
    assert ended_by_wall_clock(rec(False, "blue box: failed (timeout: wall-clock guard: 70 s)"))
    assert ended_by_wall_clock(rec(False, reasons=["agent: could not take off: take-off did not finish within 15 s"]))
    assert not ended_by_wall_clock(rec(False, reasons=["blue_box: no leg went to it"]))
    assert not ended_by_wall_clock(rec(True, "wall-clock guard"))  # a success is a success


def test_nearest_to_compares_the_instances_both_views_show(tmp_path):
    """Generated scenario 80: the FPV camera shows only the water can far from the blue box, the top view both.
    Ranked in the FPV view alone, the agent flew to the wrong can; ranked in both, it flies to the nearest."""
    out = tmp_path / "r.json"
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert run(parser.parse_args(["--random", "1", "--first-trial", "80", "--seed", "0", "--json", str(out)])) == 0
    (trial,) = json.loads(out.read_text())["trials"]
    assert trial["wording"] == "nearest_to" and trial["instruction"] == "find the water can nearest to the blue box"
    assert trial["success"], trial["requests"][0]["reasons"]


# generated trials that failed in a `--random 200` run, each for a reason fixed at its cause
REGRESSIONS = {
    # the person nearest the extinguisher stood outside the top view and the chair hid the extinguisher from the
    # FPV: the reference now comes from the other view, and the tracked person no view ranked is looked at
    97: "find the person nearest to the fire extinguisher",
    # the second leg's hover point was 0.22 m from the first's, inside the reach tolerance: it was never flown
    110: "go to the water bottle, the woman, the cleaner and the attache case",
    # the planned route squeezed through a 0.47 m gap the NMPC stalls in (now rejected; A* goes round), and the
    # judge credited the leg's relay hop, 0.18 m from the next leg's goal, to the next leg
    137: "navigate to the vacuum cleaner and the heater",
    # a red box cut off at the top image's border was faced instead of the tracked extinguisher
    177: "find the scarlet extinguisher",
}


@pytest.mark.parametrize("index", sorted(REGRESSIONS))
def test_generated_trials_that_once_failed_succeed(tmp_path, index):
    out = tmp_path / "r.json"
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert run(parser.parse_args(["--random", "1", "--first-trial", str(index), "--seed", "0",
                                  "--json", str(out)])) == 0
    (trial,) = json.loads(out.read_text())["trials"]
    assert trial["instruction"] == REGRESSIONS[index]
    assert trial["success"], trial["requests"][0]["reasons"]
