"""MovingAI .map files -> scenes the top-view renderer draws, with walls kept closed."""

from pathlib import Path

import numpy as np
import pytest

from bench.movingai import MovingAIError, map_to_scene, read_map
from sim.map_styles import CELL_M, pad_to_pixel_grid, pool_blocked

MAPS = Path(__file__).parent / "data" / "movingai"


def test_reads_the_handwritten_maps():
    m = read_map(MAPS / "two_rooms.map")
    assert m.shape == (32, 32) and m[0].all() and not m[1, 1:31].any()
    assert m[15, :12].all() and not m[15, 12:18].any()
    p = read_map(MAPS / "pillars.map")
    assert p[5, 5] and not p[1, 16]  # 'T' blocks, 'G' is passable


def test_pooling_keeps_one_cell_walls_closed():
    m = np.zeros((128, 128), bool)
    m[:, 63] = True  # a 1-cell wall, thinner than the pooled cell
    pooled = pool_blocked(m, 64)
    assert pooled.shape == (64, 64) and pooled[:, 31].all()


def test_bad_file_is_a_typed_error(tmp_path):
    f = tmp_path / "bad.map"
    f.write_text("type octile\nheight 3\nmap\n...\n")
    with pytest.raises(MovingAIError, match="header"):
        read_map(f)


def test_scene_occupancy_matches_the_map():
    from sim.render import render_top
    from world.camera import top_camera_for
    from world.occupancy import image_occupancy

    grid = pad_to_pixel_grid(read_map(MAPS / "zigzag.map"), 64)  # 40 x 40, centred in 64 x 64 blocked cells
    scene = map_to_scene(grid)
    cam = top_camera_for(scene, size_px=64)
    occ = image_occupancy(scene, cam, inflate_m=0.0)
    img = render_top(scene, cam)
    assert img.shape == (64, 64, 3)
    assert scene.arena.width == pytest.approx(64 * CELL_M)
    # sample the map's cell centres through the camera: blocked cells are occupied, open cells mostly free
    h, w = grid.shape
    cs = CELL_M
    rr, cc = np.mgrid[0:h, 0:w]
    xy = np.stack([-w * cs / 2 + (cc.ravel() + 0.5) * cs, h * cs / 2 - (rr.ravel() + 0.5) * cs, np.zeros(h * w)], 1)
    px, _ = cam.project(xy)
    px = np.rint(px).astype(int)
    seen = occ[px[:, 0], px[:, 1]].reshape(h, w)
    assert seen[grid].mean() > 0.95 and (~seen[~grid]).mean() > 0.9
