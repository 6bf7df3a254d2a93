"""The detector's training renders: an object's visibility counts the image border as an occluder."""

from __future__ import annotations

import pytest


def test_visibility_counts_the_image_border_as_an_occluder():
    """An object half outside the frame is about half visible (the benchmark's ">= 50 % visible" rule)."""
    from sim.render import render_ids
    from training.detector_dataset import _visible_fraction
    from world.camera import top_view_camera
    from world.scene import Scene, SceneObject

    cam = top_view_camera((0.0, 0.0), coverage_m=2.0)  # the frame spans x, y in [-1, 1] m on the floor
    for x, expected in ((0.0, 1.0), (1.0, 0.5), (1.15, 0.125)):
        scene = Scene(objects=(SceneObject(id="b", category="blue_box", x=x, y=0.0, size=(0.4, 0.4, 0.02)),),
                      wall_boundary=False)
        px = int((render_ids(scene, cam) == 0).sum())
        vis, inframe = _visible_fraction(scene, 0, cam, px)
        assert vis == pytest.approx(expected, abs=0.04) and inframe == pytest.approx(expected, abs=0.04), x
