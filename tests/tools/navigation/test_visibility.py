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
