"""Catalogue and scene generators: paper objects present, aliases, determinism, houses connected, arenas valid."""

import numpy as np
import pytest
from scipy import ndimage

from sim.generators import ARENA_START_XY, SCENARIO1_OBJECTS, generate_arena, generate_house, house_rooms
from sim.render import render_fpv, render_top
from sim.world import SimWorld
from world.camera import top_camera_for
from world.catalogue import CATALOGUE, PAPER_TARGETS, UnknownObjectKind, kind, make_object, resolve_name
from world.occupancy import occupancy_grid
from world.scene import Scene, SceneObject, Shape


def test_catalogue_has_every_object_the_paper_names():
    for key in ("blue_box", "black_box", "fire_extinguisher", "drawer", "briefcase", "vacuum_cleaner", "heater",
                "water_can", "landing_site", "person", "medical_bag"):
        assert key in CATALOGUE and key in PAPER_TARGETS
        assert CATALOGUE[key].tracked
    for key in ("chair", "table", "shelf", "plant", "bin", "red_box", "green_box", "yellow_box", "white_box"):
        assert key in CATALOGUE and not CATALOGUE[key].tracked
    pad = CATALOGUE["landing_site"]
    assert pad.landing_site and not pad.obstacle and pad.size_max[2] < 0.05 and pad.texture == "helipad"
    assert CATALOGUE["fire_extinguisher"].shape is Shape.CYLINDER


@pytest.mark.parametrize("text,key", [("suitcase", "briefcase"), ("the hoover", "vacuum_cleaner"),
                                      ("landing pad", "landing_site"), ("extinguisher", "fire_extinguisher"),
                                      ("first aid kit", "medical_bag"), ("chest of drawers", "drawer"),
                                      ("the blue box", "blue_box"), ("human", "person"), ("radiator", "heater")])
def test_aliases_resolve(text, key):
    assert resolve_name(text) == key
    assert kind(text).key == key


def test_unknown_kind_is_a_typed_error():
    with pytest.raises(UnknownObjectKind, match="known kinds"):
        kind("flux capacitor")
    assert resolve_name("flux capacitor") is None


def test_make_object_samples_within_the_kind():
    rng = np.random.default_rng(0)
    for key, k in CATALOGUE.items():
        o = make_object(key, f"{key}_0", 0.1, -0.2, 0.5, rng)
        assert o.category == key and o.shape is k.shape and o.obstacle == k.obstacle
        assert all(lo - 1e-9 <= s <= hi + 1e-9 for s, lo, hi in zip(o.size, k.size_min, k.size_max))
        if o.shape is Shape.CYLINDER:
            assert o.size[0] == o.size[1]
        assert "suitcase" in make_object("briefcase", "b", 0, 0, 0, rng).aliases


def test_same_seed_same_scene_and_images():
    for gen in (generate_house, generate_arena):
        a, b, c = gen(11), gen(11), gen(12)
        assert a.model_dump() == b.model_dump()
        assert a.model_dump() != c.model_dump()
        cam = top_camera_for(a, 64)
        assert np.array_equal(render_top(a, cam, seed=5), render_top(b, cam, seed=5))
    wa, wb = SimWorld(generate_arena(3), seed=2), SimWorld(generate_arena(3), seed=2)
    oa, ob = wa.observe(np.array([0, -1.1, 1.0, 1.57]), 0.5), wb.observe(np.array([0, -1.1, 1.0, 1.57]), 0.5)
    assert np.array_equal(oa.fpv_rgb, ob.fpv_rgb) and np.array_equal(oa.fpv_depth, ob.fpv_depth)


def _flood_reaches_every_room(scene):
    """Independent check: flood fill free space (0.05 m grid) from the first room's freest cell."""
    g = occupancy_grid(scene, resolution_m=0.05, z_flight=1.0, inflate_m=0.25)
    labels, _ = ndimage.label(g.free, structure=np.ones((3, 3)))
    rooms = house_rooms(scene)
    seed_rc = np.unravel_index(np.argmax(g.clearance_m), g.shape)
    reach = labels == labels[seed_rc]
    for x0, x1, y0, y1 in rooms:
        rr, cc = np.mgrid[0:g.shape[0], 0:g.shape[1]]
        xy = g.cell_to_world(np.stack([rr, cc], -1))
        inside = (xy[..., 0] > x0) & (xy[..., 0] < x1) & (xy[..., 1] > y0) & (xy[..., 1] < y1)
        if not (reach & inside).any():
            return False
    return True


# 402, 463: a door as wide as its wall span; 406, 448: more rooms drawn than the drawn size holds
@pytest.mark.parametrize("seed", [*range(12), 402, 406, 448, 463])
def test_houses_have_all_rooms_connected(seed):
    scene = generate_house(seed)
    rooms = house_rooms(scene)
    assert 2 <= len(rooms) <= 8
    assert len([o for o in scene.objects if o.category != "room_floor"]) >= len(rooms)
    assert _flood_reaches_every_room(scene)
    # materials vary between rooms in most houses
    assert scene.kind == "house" and len(scene.walls) >= 4 + len(rooms) - 1


def test_house_options_and_errors():
    s = generate_house(3, n_rooms=5, size_m=(8.0, 6.0))
    assert len(house_rooms(s)) == 5 and s.arena.width == 8.0 and s.arena.depth == 6.0
    with pytest.raises(ValueError, match="do not fit"):
        generate_house(0, n_rooms=8, size_m=4.0)
    # a blocked house is detected by the same flood fill: wall off one room completely
    closed = s.model_copy(update={"walls": s.walls + tuple(
        type(s.walls[0])(x0=a, y0=b, x1=c, y1=d) for a, b, c, d in _room_box(house_rooms(s)[0]))})
    assert not _flood_reaches_every_room(closed)


def _room_box(room):
    x0, x1, y0, y1 = room
    return ((x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0))


def test_whole_house_fits_under_the_top_camera():
    s = generate_house(4)
    cam = top_camera_for(s, 64)
    a = s.arena
    corners = np.array([[a.xmin, a.ymin, 0], [a.xmax, a.ymax, 0], [a.xmin, a.ymax, 0], [a.xmax, a.ymin, 0]])
    px, d = cam.project(corners)
    assert cam.in_image(px, d).all()


@pytest.mark.parametrize("seed", range(8))
def test_arena_scenes(seed):
    s = generate_arena(seed)
    assert s.kind == "arena" and s.arena.width == 3.0 and s.arena.depth == 3.0
    cats = [o.category for o in s.objects]
    for c in SCENARIO1_OBJECTS:
        assert c in cats
    for o in s.objects:
        assert s.arena.contains_xy(o.x, o.y)
        assert np.hypot(o.x - ARENA_START_XY[0], o.y - ARENA_START_XY[1]) > 0.45
    obs = [o for o in s.objects if o.obstacle]
    for i, a in enumerate(obs):  # footprints do not overlap
        for b in obs[i + 1:]:
            assert not a.contains_xy(b.footprint_polygon()).any() and not b.contains_xy(a.footprint_polygon()).any()
    # the drone's start is free at flight altitude
    g = occupancy_grid(s)
    assert g.is_free_xy(np.array([ARENA_START_XY]))[0]


def test_arena_with_given_objects():
    pad = SceneObject(id="landing_site_0", category="landing_site", x=0.8, y=0.8, size=(0.7, 0.7, 0.01),
                      obstacle=False, landing_site=True, texture="helipad")
    s = generate_arena(1, objects=[pad, "landing_site", "person", "medical_bag"], n_distractors=2)
    assert s.object("landing_site_0").x == 0.8
    assert len(s.by_category("landing_site")) == 2 and len(s.objects) == 6
    assert len({o.id for o in s.objects}) == len(s.objects)
    rgb, depth = render_fpv(s, SimWorld(s).fpv_camera_at(np.array([0, -1.1, 1.0]), 1.57))
    assert rgb.shape == (85, 128, 3) and depth.shape == (85, 128)


def test_scene_json_round_trip():
    s = generate_house(2)
    assert Scene.model_validate_json(s.model_dump_json()) == s


@pytest.mark.parametrize("seed", range(4))
def test_house_rooms_connected_on_the_64px_top_view_grid(seed):
    """What the top-view planner's labels use: the pixel occupancy of a 64 x 64 top image, 4-connected."""
    from world.occupancy import image_occupancy

    scene = generate_house(seed)
    cam = top_camera_for(scene, 64)
    labels, _ = ndimage.label(~image_occupancy(scene, cam))
    big = np.argmax(np.bincount(labels.ravel())[1:]) + 1
    for x0, x1, y0, y1 in house_rooms(scene):
        (r0, c0), (r1, c1) = cam.project(np.array([[x0, y1, 0.0], [x1, y0, 0.0]]))[0].round().astype(int)
        assert (labels[r0:r1, c0:c1] == big).any()


def test_house_floor_material_does_not_depend_on_the_hash_seed():
    """Room floors can tie for the most common material; the scene's choice must come from the seed alone."""
    import json
    import os
    import subprocess
    import sys

    code = ("import json; from sim.generators import generate_house; "
            "print(json.dumps([generate_house(s).floor_material for s in range(8)]))")
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120,
                           env={**os.environ, "PYTHONHASHSEED": h}).stdout for h in ("1", "2", "3")]
    assert len(set(runs)) == 1, runs
    assert len(set(json.loads(runs[0]))) > 1  # the seeds do pick different floors
