"""The offline agent's instruction parser on the paper's four instructions and paraphrases."""

from __future__ import annotations

import pytest

from server.agents.parsing import InstructionError, parse_instruction

PAPER = [
    ("find the blue box, fire extinguisher, and the black box.", ["blue box", "fire extinguisher", "black box"]),
    ("find the drawer", ["drawer"]),  # scenario 1's follow-up
    ("find the drawer and the blue box.", ["drawer", "blue box"]),
    ("find the briefcase, vacuum cleaner, heater, and the water can.",
     ["briefcase", "vacuum cleaner", "heater", "water can"]),
]

PARAPHRASES = [
    ("Please fly to the blue box, the fire extinguisher and the black box!", ["blue box", "fire extinguisher", "black box"]),
    ("Go to the blue box; fire extinguisher; black box", ["blue box", "fire extinguisher", "black box"]),
    ("Can you find a blue box, a fire extinguisher & a black box?", ["blue box", "fire extinguisher", "black box"]),
    ("Now find the drawer too.", ["drawer"]),
    ("also go to the drawer", ["drawer"]),
    ("Navigate to the drawer, and then to the blue box", ["drawer", "blue box"]),
    ("Locate the briefcase, the vacuum cleaner, the heater as well as the water can",
     ["briefcase", "vacuum cleaner", "heater", "water can"]),
    ("look for the suitcase and the extinguisher", ["suitcase", "extinguisher"]),
    ("FIND THE DRAWER AND THE BLUE BOX", ["drawer", "blue box"]),
    ("find “the drawer” and the blue box…", ["drawer", "blue box"]),
]


@pytest.mark.parametrize("text,targets", PAPER + PARAPHRASES)
def test_targets_in_order(text, targets):
    p = parse_instruction(text)
    assert p.task == "navigate"
    assert p.targets == targets


@pytest.mark.parametrize("text", ["find the cleanest landing site for the drone.",
                                  "Find the cleanest landing site for the drone",
                                  "land on the least cluttered landing pad",
                                  "where is the safest place to land?",
                                  "pick the clearest landing spot and land there"])
def test_landing_site_is_a_least_cluttered_ranking(text):
    p = parse_instruction(text)
    assert p.task == "landing_site"
    assert p.criterion == "least_cluttered"
    assert p.targets == ["landing site"]


@pytest.mark.parametrize("text,ordered,targets", [
    ("first go to the drawer, then the blue box", True, ["drawer", "blue box"]),
    ("go to the blue box after the drawer", True, ["drawer", "blue box"]),  # "after" reverses the spoken order
    ("fly to the heater, then the briefcase", True, ["heater", "briefcase"]),
    ("find the drawer and the blue box", False, ["drawer", "blue box"]),
    # wordings from the generated scenarios (sim.random_scenarios): "first-aid" orders nothing
    ("find the first-aid bag and the heater", False, ["first-aid bag", "heater"]),
    ("start with the upright vacuum, next the first-aid bag", True, ["upright vacuum", "first-aid bag"]),
])
def test_explicit_order_words(text, ordered, targets):
    p = parse_instruction(text)
    assert p.ordered is ordered
    assert p.targets == targets


def test_nearest_to():
    p = parse_instruction("find the medical bag nearest to the person")
    assert (p.task, p.targets, p.criterion, p.reference) == ("nearest_to", ["medical bag"], "nearest_to", "person")


@pytest.mark.parametrize("text", ["", "   ", "and then", "please"])
def test_nothing_to_find_is_a_typed_error_with_a_hint(text):
    with pytest.raises(InstructionError, match="find"):
        parse_instruction(text)


def test_duplicates_are_dropped_but_order_kept():
    assert parse_instruction("find the drawer, the blue box and the drawer").targets == ["drawer", "blue box"]


def test_targets_then_landing():
    p = parse_instruction("find the drawer and the blue box, then land on the cleanest landing pad")
    assert p.task == "navigate" and p.targets == ["drawer", "blue box"] and p.then_land and p.ordered


@pytest.mark.parametrize("text", ["pick the least cluttered pad and land on it", "choose the clearest pad, then land",
                                  "select the safest landing spot and land there"])
def test_a_pad_picked_by_how_clear_it_is_is_the_landing_choice_not_a_target(text):
    """The split on "and" used to leave "pick the least cluttered pad" as a target to visit before landing
    (``bench wording`` found it in 4 of 200 generated requests)."""
    p = parse_instruction(text)
    assert p.task == "landing_site" and p.targets == ["landing site"] and not p.then_land


def test_the_wording_bench_compares_the_parse_with_what_the_generator_meant():
    from bench.wording import read_request
    from sim.random_scenarios import random_scenario

    drawn = random_scenario(0, 64)  # "pick the least cluttered pad and land on it"
    assert drawn.intended.task == "landing_site"
    got = read_request(drawn, lambda phrase: "landing_site" if "landing" in phrase else None)
    assert got.parse_ok and got.understood_ok, got.why
    wrong = read_request(drawn, lambda phrase: None)  # a text side that understands nothing
    assert got.parse_ok and not wrong.understood_ok and "understood as None" in wrong.why
