"""The order of a mission's legs."""

from __future__ import annotations

from tools.navigation.ordering import explicit_order, has_order_words


def test_order_words():
    assert has_order_words("go to the drawer first, then the blue box")
    assert not has_order_words("find the drawer and the blue box")
    assert explicit_order(["blue box", "drawer"], "find the blue box, but first the drawer") == [1, 0]
    assert explicit_order(["drawer", "blue box"], "the drawer, then the blue box") == [0, 1]


def test_a_hyphenated_first_names_a_thing_and_orders_nothing():
    """'first-aid bag' (a generated wording) once moved the bag to the front of an ordered mission."""
    assert not has_order_words("find the first-aid bag and the heater")
    assert explicit_order(["upright vacuum", "first-aid bag"],
                          "start with the upright vacuum, next the first-aid bag") == [0, 1]
