"""Map-style grid generators (maze, rooms, warehouse, cave): connected free space, valid .map files, and scenes
whose inflated top-view occupancy keeps the grid's connectivity."""

import numpy as np
import pytest
from scipy import ndimage

from bench.movingai import map_style_of, read_map, write_map
from sim.map_styles import MAP_STYLES, MapStyleError, generate_map_style, pad_to_pixel_grid, style_grid

EIGHT = np.ones((3, 3))


def _free_components(blocked: np.ndarray) -> int:
    return ndimage.label(~blocked, structure=EIGHT)[1]


@pytest.mark.parametrize("style", MAP_STYLES)
def test_style_grids_are_seeded_connected_and_fit_the_planner_grid(style):
    for seed in (0, 1, 2):
        g = style_grid(style, seed)
        assert g.dtype == bool and max(g.shape) <= 64
        assert 0.15 < (~g).mean() < 0.95, f"{style} {seed}: free fraction {(~g).mean():.2f}"
        assert _free_components(g) == 1
        assert np.array_equal(g, style_grid(style, seed))
    assert not np.array_equal(style_grid(style, 0), style_grid(style, 1))


@pytest.mark.parametrize("style", MAP_STYLES)
def test_inflated_top_view_occupancy_keeps_the_grid_connected(style):
    from world.camera import top_camera_for
    from world.occupancy import image_occupancy

    scene = generate_map_style(style, 3)
    occ = image_occupancy(scene, top_camera_for(scene, size_px=64))  # the planner's map, 0.25 m inflation
    assert _free_components(occ) == 1 and (~occ).mean() > 0.1


def test_generated_maps_round_trip_as_movingai_files(tmp_path):
    for style in MAP_STYLES:
        g = style_grid(style, 5)
        f = write_map(tmp_path / f"{style}-gen-5.map", g)
        assert f.read_text().startswith(f"type octile\nheight {g.shape[0]}\nwidth {g.shape[1]}\nmap\n")
        assert np.array_equal(read_map(f), g)
        assert map_style_of(f.name) == style


def test_style_names_of_benchmark_files():
    assert map_style_of("maze-32-32-2.map") == "maze"
    assert map_style_of("room-64-64-8.map") == "rooms"
    assert map_style_of("Berlin_1_256.map") == "street"
    assert map_style_of("den312d.map") == "cave"
    assert map_style_of("zigzag.map") == "other"


def test_padding_gives_whole_pixels_per_cell():
    g = np.zeros((21, 19), bool)
    p = pad_to_pixel_grid(g, 64)
    assert p.shape == (32, 32) and (~p).sum() == g.size  # centred in blocked padding
    assert pad_to_pixel_grid(np.zeros((40, 40), bool), 64).shape == (64, 64)


def test_unknown_style_is_a_clear_error():
    with pytest.raises(MapStyleError, match="choose from"):
        style_grid("castle", 0)


def test_training_scene_seeds_name_their_kind():
    from training.scenes import MAP_STYLE_SEED_BASE, scene_kind

    assert scene_kind(7) == "house" and scene_kind(10) == "arena"
    assert [scene_kind(2_000_000 + MAP_STYLE_SEED_BASE + i) for i in range(5)] == [*MAP_STYLES, MAP_STYLES[0]]
