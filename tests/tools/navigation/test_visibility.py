"""What the cameras show: the top-view planner's coverage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.tools.scenes import context
from tools.navigation.visibility import in_top_view


@pytest.fixture(scope="module")
def ctx(views_scene, detector):
    return context(views_scene, detector)


def test_top_view_gap_is_zero_inside_and_the_distance_to_the_view_outside(ctx):
    from tools.navigation.visibility import TOP_ENTRY_MARGIN_PX, top_view_gap_m

    cam = ctx.observation.top_camera
    inner = cam.pixel_to_plane(np.array([[TOP_ENTRY_MARGIN_PX * cam.width / 64.0] * 2]), 0.0)[0, :2]
    corner = np.sign(inner)  # the inner view's corner, on the side of the image's first pixel
    pts = np.array([[0.0, 0.0], inner, inner + 0.3 * corner * [1, 0], inner + 0.3 * corner])
    gap = top_view_gap_m(cam, pts)
    assert gap[0] == 0 and gap[1] == 0 and in_top_view(cam, pts[:2]).all() and not in_top_view(cam, pts[2:]).any()
    assert abs(gap[2] - 0.3) < 0.02 and abs(gap[3] - 0.3 * math.sqrt(2)) < 0.03


def test_the_gap_to_the_top_view_counts_only_pixels_a_relay_can_use():
    """A relay point must be a free pixel of the top image: a point outside the view beside a tall box at the
    view's border is measured to the nearest free pixel, not to the box (scenario 3's vacuum cleaner: a hover
    point 0.36 m from the view needed a 0.62 m relay link, over the 0.6 m limit, and its next leg fell to A*)."""
    from tests.tools.scenes import arena, obj
    from tools.navigation.legs import _relay_px
    from tools.navigation.visibility import RELAY_MAX_M, top_view_free_xy, top_view_gap_m

    scene = arena([obj("drawer", 0.95, 0.0, size=(0.3, 0.3, 1.2))])
    c = context(scene)
    cam = c.observation.top_camera
    free = top_view_free_xy(c, 1.0)
    assert top_view_free_xy(c, 1.0) is free  # computed once
    outside = np.array([[1.25, 0.0], [1.25, -0.6]])  # beside the box; in the clear, further along the border
    plain, counted = top_view_gap_m(cam, outside), top_view_gap_m(cam, outside, free)
    assert counted[0] > plain[0] + 0.15, (plain, counted)  # the box's pixels are no relay
    assert counted[1] == pytest.approx(plain[1], abs=0.02)  # nothing in the way: about the same
    assert (top_view_gap_m(cam, np.zeros((1, 2)), free) == 0).all()
    # the relay a top-view leg takes (legs._relay_px) is one of those pixels: in the clear its link is the gap;
    # beside the box the plain gap promised one within RELAY_MAX_M and there is none
    cam64 = cam.resized(64, 64)
    relay = [_relay_px(c, p, 1.0, 64, is_start=False) for p in outside]
    assert relay[1] is not None
    assert np.hypot(*(cam64.pixel_to_plane(relay[1][None], 0.0)[0, :2] - outside[1])) == pytest.approx(counted[1])
    assert plain[0] < RELAY_MAX_M and relay[0] is None


def test_a_relay_point_keeps_out_of_a_gap_the_nmpc_may_stall_in():
    """Scenario 3, trial 3: the hover point past the vacuum cleaner lies outside the top view, and the free pixel
    nearest it sits in the gap between the vacuum cleaner and the shelf. Every path to a relay there squeezed
    through that gap, so the top-view leg fell to A*; the relay is now the nearest pixel out of the gap."""
    from sim.scenario import load_scenario
    from tools.navigation.legs import _relay_px
    from tools.navigation.paths import nmpc_squeezed
    from tools.navigation.visibility import top_view_free_xy

    trial = load_scenario("scenario3").trial(3)
    c = context(trial.scene, drone_start=(0.63, 0.88, 1.0))
    goal = np.array([-0.225, 1.175])
    free = top_view_free_xy(c, 1.0)
    nearest = free[np.argmin(np.hypot(*(free - goal).T))]
    assert nmpc_squeezed(c, nearest[None], 1.0)[0]
    cam64 = c.observation.top_camera.resized(64, 64)
    relay = _relay_px(c, goal, 1.0, 64, is_start=False)
    assert relay is not None
    relay_xy = cam64.pixel_to_plane(relay[None], 0.0)[0, :2]
    assert not nmpc_squeezed(c, relay_xy[None], 1.0)[0], relay_xy
