"""The order of a mission's legs."""

from __future__ import annotations

from tools.navigation.ordering import explicit_order, has_order_words


def test_order_words():
    assert has_order_words("go to the drawer first, then the blue box")
    assert not has_order_words("find the drawer and the blue box")
    assert explicit_order(["blue box", "drawer"], "find the blue box, but first the drawer") == [1, 0]
    assert explicit_order(["drawer", "blue box"], "the drawer, then the blue box") == [0, 1]
