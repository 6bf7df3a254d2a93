"""Decoding hand-made masks into ordered start -> goal paths."""

import numpy as np

from planners.diffusion.decode import decode_mask
from planners.masks import rasterize_polyline, trajectory_mask
from world.geometry import path_length


def _l_shaped(h=32):
    return trajectory_mask((h, h), np.array([[4, 4], [4, 25], [25, 25]]), 1).astype(float)


def test_decodes_an_l_shaped_mask_in_order():
    res = decode_mask(_l_shaped(), (4, 4), (25, 25))
    assert res.ok and res.gap_px == 0
    p = res.path_px
    assert tuple(p[0]) == (4, 4) and tuple(p[-1]) == (25, 25)
    assert np.all(np.abs(np.diff(p, axis=0)).max(1) == 1)  # 8-connected chain
    assert abs(path_length(p) - 42) < 3  # follows the L (21 + 21 px), not the diagonal (29.7 px)
    assert np.abs(p[:, 0] - 4).min() == 0 and p[len(p) // 2 - 3, 0] <= 5  # goes along row 4 first


def test_follows_the_mask_not_the_shortcut():
    # a detour mask: the straight line between the ends is unmarked, so the decode must go around
    m = trajectory_mask((32, 32), np.array([[16, 2], [3, 16], [16, 29]]), 1).astype(float)
    res = decode_mask(m, (16, 2), (16, 29))
    assert res.ok
    assert res.path_px[:, 0].min() <= 4  # it went up to the detour's apex


def test_small_gap_is_tolerated_large_gap_fails():
    m = _l_shaped()
    m[4, 12:14] = 0  # a 2-px hole in a 3-px wide line: still connected within the band
    m[3:6, 12:14] = 0
    ok = decode_mask(m, (4, 4), (25, 25), max_gap_px=3)
    assert ok.ok and 1 <= ok.gap_px <= 3
    broken = _l_shaped()
    broken[2:7, 10:18] = 0  # an 8-px break
    res = decode_mask(broken, (4, 4), (25, 25), max_gap_px=3)
    assert not res.ok and res.path_px is None


def test_empty_mask_is_a_failed_decode():
    res = decode_mask(np.zeros((32, 32)), (4, 4), (25, 25))
    assert not res.ok and "connect" in res.reason


def test_endpoint_outside_is_reported():
    res = decode_mask(_l_shaped(), (4, 4), (40, 25))
    assert not res.ok and "outside" in res.reason


def test_rasterize_polyline_marks_the_segment():
    m = rasterize_polyline((10, 10), np.array([[0, 0], [0, 9]]))
    assert m[0].all() and m.sum() == 10


def test_known_obstacles_shift_the_chain_within_the_stroke():
    # a 3-px wide straight stroke whose middle row is blocked over a stretch: the chain moves to the stroke's
    # edge there and stays on marked pixels (gap 0); blind, it would run through the blocked pixels
    m = trajectory_mask((32, 32), np.array([[16, 2], [16, 29]]), 1).astype(float)
    blocked = np.zeros((32, 32), bool)
    blocked[15:17, 10:20] = True  # rows 15-16 of the stroke (rows 15-17) blocked; row 17 stays open
    blind = decode_mask(m, (16, 2), (16, 29))
    assert blind.ok and blocked[tuple(np.rint(blind.path_px).astype(int).T)].any()
    res = decode_mask(m, (16, 2), (16, 29), blocked=blocked)
    assert res.ok and res.gap_px == 0
    rc = np.rint(res.path_px).astype(int)
    assert not blocked[rc[:, 0], rc[:, 1]].any()


def test_a_mask_through_a_known_obstacle_fails_instead_of_rerouting():
    # the obstacle covers the whole stroke (and its corridor): the decoder does not search around it
    m = trajectory_mask((32, 32), np.array([[16, 2], [16, 29]]), 1).astype(float)
    blocked = np.zeros((32, 32), bool)
    blocked[8:25, 14:18] = True
    res = decode_mask(m, (16, 2), (16, 29), blocked=blocked)
    assert not res.ok and "connect" in res.reason


def test_start_and_goal_in_one_pixel_decode_to_both_points():
    # a target right where the path starts (the FPV's entry point): the plan is the short hop, not one point
    res = decode_mask(_l_shaped(), (4.2, 4.1), (3.8, 4.4))
    assert res.ok and res.path_px.tolist() == [[4.2, 4.1], [3.8, 4.4]]
