"""Scenario files: they load, their trials are deterministic and valid, and bad files fail clearly."""

import numpy as np
import pytest

from sim.scenario import ScenarioError, list_scenarios, load_scenario


def test_the_papers_four_scenarios_are_shipped():
    assert list_scenarios() == ["scenario1", "scenario2", "scenario3", "scenario4"]
    s1 = load_scenario("scenario1")
    assert [r.instruction for r in s1.requests] == ["find the blue box, fire extinguisher, and the black box",
                                                     "find the drawer"]


@pytest.mark.parametrize("name", ["scenario1", "scenario2", "scenario3", "scenario4"])
def test_trials_are_deterministic_jittered_and_collision_free(name):
    scenario = load_scenario(name)
    a, b, other = scenario.trial(3), scenario.trial(3), scenario.trial(4)
    assert a.scene == b.scene and np.array_equal(a.drone_start, b.drone_start)
    assert a.scene != other.scene
    nominal = {o.id: (o.x, o.y) for o in scenario.objects}
    for obj in a.scene.objects:
        dx, dy = obj.x - nominal[obj.id][0], obj.y - nominal[obj.id][1]
        assert max(abs(dx), abs(dy)) <= scenario.randomisation.object_jitter_m + 1e-9
        # the drone never starts inside an obstacle
        assert not (obj.obstacle and obj.contains_xy(a.drone_start[None, :2], margin=0.3).any())


def test_unknown_scenario_and_bad_targets_say_what_to_do(tmp_path):
    with pytest.raises(ScenarioError, match="known:"):
        load_scenario("scenario99")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\ntitle: t\ndrone_start: {x: 0, y: 0}\nobjects:\n"
                   "  - {kind: blue_box, id: b0, x: 0.5, y: 0.5}\n"
                   "requests:\n  - {instruction: find the teapot, targets: [teapot]}\n")
    with pytest.raises(ScenarioError, match="teapot"):
        load_scenario(bad)
    bad.write_text("name: [unclosed")
    with pytest.raises(ScenarioError, match="YAML"):
        load_scenario(bad)
