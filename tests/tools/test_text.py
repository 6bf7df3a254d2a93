"""The offline detector's text side: paraphrases onto catalogue categories with the bundled sentence encoder."""

from __future__ import annotations

import pytest

from tools.detection.text import PhraseMatcher, normalize_phrase
from training.detector_dataset import vocabulary


@pytest.fixture(scope="module")
def matcher():
    return PhraseMatcher(vocabulary())


def test_normalize():
    assert normalize_phrase("The Fire-Extinguisher.") == "fire extinguisher"
    assert normalize_phrase("  a   blue_box ") == "blue box"


@pytest.mark.parametrize("phrase,category", [
    ("suitcase", "briefcase"), ("the extinguisher", "fire_extinguisher"), ("landing pad", "landing_site"),
    ("a hoover", "vacuum_cleaner"), ("drone landing platform", "landing_site"), ("portable heater", "heater"),
    ("first-aid box", "medical_bag"), ("blue storage box", "blue_box"), ("set of drawers", "drawer"),
])
def test_paraphrases(matcher, phrase, category):
    assert matcher.match(phrase).category == category


@pytest.mark.parametrize("phrase", ["spaceship", "the moon", ""])
def test_nothing_matches(matcher, phrase):
    m = matcher.match(phrase)
    assert m.category is None


def test_ambiguous_is_not_guessed(matcher):
    m = matcher.match("box")  # blue? black? cardboard? — the margin rule refuses to pick
    assert m.category is None and m.runner_up is not None
