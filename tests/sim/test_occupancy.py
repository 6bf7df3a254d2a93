"""Occupancy at flight altitude: which obstacles count, exact inflation, geofence, grid <-> world, image grid."""

import math

import numpy as np
import pytest

from world.camera import top_view_camera
from world.occupancy import clearance_px, image_occupancy, occupancy_grid
from world.scene import Arena, Scene, SceneObject, Shape, Wall


def _box(x=0.0, y=0.0, h=1.5, yaw=0.0, **kw):
    return SceneObject(id="b", category="shelf", x=x, y=y, yaw=yaw, size=(0.6, 0.4, h), **kw)


def test_inflation_is_a_disc_minkowski_sum():
    scene = Scene(objects=(_box(yaw=0.3),))
    g = occupancy_grid(scene, resolution_m=0.04, inflate_m=0.25)
    rr, cc = np.mgrid[0:g.shape[0], 0:g.shape[1]]
    xy = g.cell_to_world(np.stack([rr, cc], -1)).reshape(-1, 2)
    o = scene.objects[0]
    # distance to the rotated rectangle, brute force over a dense sampling of its boundary and inside test
    poly = o.footprint_polygon()
    t = np.linspace(0, 1, 200)[:, None]
    edge = np.concatenate([poly[i] * (1 - t) + poly[(i + 1) % 4] * t for i in range(4)])
    d = np.sqrt(((xy[:, None, :] - edge[None]) ** 2).sum(-1)).min(1)
    d[o.contains_xy(xy)] = 0.0
    geofence = np.minimum.reduce([xy[:, 0] + 1.5, 1.5 - xy[:, 0], xy[:, 1] + 1.5, 1.5 - xy[:, 1]])
    expect = np.minimum(d, geofence)
    assert np.abs(g.clearance_m.ravel() - expect).max() < 0.005
    occ = g.occupied.ravel()
    assert occ[expect < 0.24].all() and not occ[expect > 0.26].any()
    # rounded corners: the cell diagonal off a corner at 0.2 m is free along the diagonal beyond 0.25 m only
    assert occ[expect <= 0.25].all()


def test_only_obstacles_reaching_the_flight_band_count():
    low = SceneObject(id="low", category="blue_box", x=-0.8, y=0.0, size=(0.4, 0.4, 0.4))
    table = SceneObject(id="t", category="table", x=0.8, y=0.0, size=(0.8, 0.6, 0.75))
    lamp = SceneObject(id="l", category="lamp", shape=Shape.CYLINDER, x=0.0, y=0.8, size=(0.3, 0.3, 1.6))
    pad = SceneObject(id="p", category="landing_site", x=0.0, y=-0.8, size=(0.7, 0.7, 0.01), obstacle=False)
    hanging = SceneObject(id="h", category="lamp", x=0.0, y=0.0, size=(0.2, 0.2, 0.2), z0=2.0)
    g = occupancy_grid(Scene(objects=(low, table, lamp, pad, hanging)), z_flight=1.0, band=0.3, inflate_m=0.2)
    at = lambda x, y: bool(g.occupied[tuple(g.world_to_cell(np.array([x, y])))])  # noqa: E731
    assert not at(-0.8, 0.0)       # 0.4 m box: the drone flies over it
    assert at(0.8, 0.0)            # 0.75 m table reaches 0.7 m
    assert at(0.0, 0.8) and at(0.0, 0.8 + 0.15 + 0.19) and not at(0.0, 0.8 + 0.15 + 0.22)
    assert not at(0.0, -0.8)       # landing pad: not an obstacle
    assert not at(0.0, 0.0)        # hangs above the band
    g2 = occupancy_grid(Scene(objects=(low,)), z_flight=0.3, band=0.1)
    assert bool(g2.occupied[tuple(g2.world_to_cell(np.array([-0.8, 0.0])))])  # low flight: now it blocks


def test_geofence_and_walls_are_occupied():
    scene = Scene(walls=(Wall(x0=-1.5, y0=0.0, x1=0.5, y1=0.0),))
    g = occupancy_grid(scene, resolution_m=0.05, inflate_m=0.25)
    assert g.occupied[0].all() and g.occupied[-1].all() and g.occupied[:, 0].all() and g.occupied[:, -1].all()
    assert bool(g.occupied[tuple(g.world_to_cell(np.array([-0.5, 0.2])))])
    assert not g.occupied[tuple(g.world_to_cell(np.array([-0.5, 0.4])))]
    assert not g.occupied[tuple(g.world_to_cell(np.array([1.0, 0.0])))]  # past the wall's end (+0.05 cap + 0.25)


def test_cell_world_round_trip_and_orientation():
    g = occupancy_grid(Scene(arena=Arena(xmin=-2, xmax=1, ymin=-1, ymax=1.5)), resolution_m=0.1)
    assert g.shape == (25, 30)
    rc = np.random.default_rng(0).integers(0, 25, (50, 2))
    assert np.array_equal(g.world_to_cell(g.cell_to_world(rc)), rc)
    assert np.allclose(g.cell_to_world(np.array([0, 0])), [-1.95, 1.45])  # row 0 is the +y edge
    assert g.is_free_xy(np.array([[0.0, 0.0]]))[0] and not g.is_free_xy(np.array([[5.0, 0.0]]))[0]
    with pytest.raises(ValueError, match="resolution_m"):
        occupancy_grid(Scene(), resolution_m=0)


def test_image_occupancy_matches_metric_grid_at_each_pixels_floor_point():
    scene = Scene(objects=(_box(x=0.4, y=-0.3, yaw=0.7), _box(x=-0.5, y=0.5, h=2.0)))
    cam = top_view_camera((0.0, 0.0), 2.0, 3.0, 64)
    occ = image_occupancy(scene, cam, inflate_m=0.25)
    rr, cc = np.mgrid[0:64, 0:64]
    floor = cam.pixel_to_plane(np.stack([rr.ravel(), cc.ravel()], 1).astype(float), 0.0)
    g = occupancy_grid(scene, resolution_m=0.01, inflate_m=0.25)
    rc = g.world_to_cell(floor[:, :2])
    ref = g.occupied[rc[:, 0], rc[:, 1]].reshape(64, 64)
    assert (occ != ref).mean() < 0.01  # grid discretisation only
    # tall objects do not grow in the occupancy image: it is their floor footprint, not their imaged top
    (c,), _ = cam.project(np.array([[-0.5, 0.5, 0.0]]))
    assert occ[int(round(c[0])), int(round(c[1]))]


def test_clearance_px():
    occ = np.zeros((20, 30), bool)
    occ[5, 7] = True
    cl = clearance_px(occ)
    rr, cc = np.mgrid[0:20, 0:30]
    assert np.allclose(cl, np.hypot(rr - 5, cc - 7))
    assert (clearance_px(np.zeros((4, 4), bool)) > 5).all()
    assert math.isclose(clearance_px(np.ones((3, 3), bool)).max(), 0.0)


def test_covering_cylinders_contain_the_footprint_and_hug_long_boxes():
    """The NMPC's obstacle model: the union of an object's cylinders contains its footprint, a long box gets a
    row of small circles instead of one big one, a compact box or a cylinder one circle."""
    import math

    from world.scene import SceneObject, Shape

    shelf = SceneObject(id="s", category="shelf", x=0.3, y=-0.2, yaw=0.7, size=(1.2, 0.35, 1.1))
    cyl = shelf.covering_cylinders()
    assert len(cyl) == 4 and all(c[3] == shelf.top for c in cyl)
    assert max(c[2] for c in cyl) < 0.5 * shelf.radius
    rng = np.random.default_rng(0)
    local = rng.uniform(-0.5, 0.5, (2000, 2)) * np.array(shelf.size[:2])  # points of the footprint
    c, s = math.cos(shelf.yaw), math.sin(shelf.yaw)
    pts = local @ np.array([[c, s], [-s, c]]) + np.array([shelf.x, shelf.y])
    d = np.min([np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) - r for cx, cy, r, _ in cyl], axis=0)
    assert (d <= 1e-9).all()
    box = SceneObject(id="b", category="blue_box", x=0, y=0, size=(0.4, 0.35, 0.4))
    assert box.covering_cylinders() == [(0, 0, box.radius, 0.4)]
    can = SceneObject(id="c", category="bin", shape=Shape.CYLINDER, x=1, y=1, size=(0.3, 0.3, 0.5))
    assert can.covering_cylinders() == [(1, 1, 0.15, 0.5)]
