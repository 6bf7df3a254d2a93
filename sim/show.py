"""``agentic-diffusion scene show``: render a generated scene so a person can look at it.

Writes to ``--out``: ``top.png`` (top camera), ``fpv.png`` + ``fpv_depth.png`` (drone camera, depth colourised,
black = no reading), ``occupancy.png`` (top view with the flight-altitude occupancy of its pixels in red and an
A* path from the drone to the farthest reachable free pixel in yellow), ``ids.png`` (per-pixel object ids) and
``scene.json`` (the scene itself).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import cv2
import numpy as np

from sim.generators import ARENA_START_XY, generate
from sim.render import DomainRandomization, colorize_depth, render_fpv, render_ids, render_top
from sim.world import SimWorld, drone_marker
from world.astar import astar
from world.occupancy import clearance_px, image_occupancy, occupancy_grid
from world.scene import Scene


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0, help="scene seed (same seed, same scene and images)")
    parser.add_argument("--out", type=Path, default=Path("scene_show"), help="output folder (created)")
    parser.add_argument("--kind", choices=("arena", "house"), default="arena", help="flight arena or house")
    parser.add_argument("--top-px", type=int, default=256, help="top image side in pixels (system uses 128)")
    parser.add_argument("--fpv-size", type=str, default="384x255", help="FPV WIDTHxHEIGHT (system uses 128x85)")
    parser.add_argument("--randomize", action="store_true", help="apply domain randomisation (lighting, noise)")
    parser.add_argument("--supersample", type=int, default=2, help="rays per pixel per axis (anti-aliasing)")
    parser.add_argument("--readme-images", type=Path, default=None, metavar="DIR",
                        help="instead: write DIR/top_view.png and DIR/fpv_view.png of the README's arena scene")


def default_drone_pose(scene: Scene) -> np.ndarray:
    """(x, y, z, yaw) where a scenario would put the drone: the arena start facing +y; in a house the free
    cell with the most clearance, facing along its longest free line of sight."""
    if scene.kind == "arena":
        return np.array([ARENA_START_XY[0], ARENA_START_XY[1], 1.0, math.pi / 2])
    grid = occupancy_grid(scene, resolution_m=0.1)
    rc = np.unravel_index(np.argmax(grid.clearance_m), grid.shape)
    xy = grid.cell_to_world(np.array(rc))
    best, best_d = 0.0, -1.0
    for a in np.linspace(-math.pi, math.pi, 24, endpoint=False):
        d = np.arange(0.1, 8.0, 0.1)
        pts = xy + np.stack([np.cos(a) * d, np.sin(a) * d], 1)
        ok = grid.is_free_xy(pts)
        reach = d[np.argmin(ok)] if not ok.all() else d[-1]
        if reach > best_d:
            best, best_d = a, reach
    return np.array([xy[0], xy[1], 1.0, best])


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as e:
        raise SystemExit(f"--fpv-size must look like 128x85, got {text!r}") from e
    return w, h


README_SCENE = dict(seed=0, n_distractors=2)  # scenario-1 objects: blue/black box on top, extinguisher in FPV


def write_readme_images(folder: Path) -> list[Path]:
    """The README's pictures: the paper's scenario-1 objects in the arena, both cameras, drone at the start."""
    from sim.generators import generate_arena

    folder.mkdir(parents=True, exist_ok=True)
    scene = generate_arena(README_SCENE["seed"], n_distractors=README_SCENE["n_distractors"])
    world = SimWorld(scene, top_size_px=384, fpv_size=(480, 320))
    pose = default_drone_pose(scene)
    top = render_top(scene, world.top_camera, extra_objects=(drone_marker(pose[:3], pose[3]),), supersample=2)
    rgb, _ = render_fpv(scene, world.fpv_camera_at(pose[:3], pose[3]), supersample=2)
    paths = [folder / "top_view.png", folder / "fpv_view.png"]
    for path, img in zip(paths, (top, rgb)):
        cv2.imwrite(str(path), np.ascontiguousarray(img[..., ::-1]))
    return paths


def run(args: argparse.Namespace) -> int:
    if args.readme_images is not None:
        for path in write_readme_images(args.readme_images):
            print(f"wrote {path}")
        return 0
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    scene = generate(args.kind, args.seed)
    fw, fh = _parse_size(args.fpv_size)
    world = SimWorld(scene, seed=args.seed, top_size_px=args.top_px, fpv_size=(fw, fh),
                     randomization=DomainRandomization() if args.randomize else None)
    pose = default_drone_pose(scene)
    drone = drone_marker(pose[:3], pose[3])
    k = max(1, int(args.supersample))
    top = render_top(scene, world.top_camera, randomization=world.params, extra_objects=(drone,), supersample=k)
    fcam = world.fpv_camera_at(pose[:3], pose[3])
    rgb, depth = render_fpv(scene, fcam, randomization=world.params, supersample=k)
    occ = image_occupancy(scene, world.top_camera)
    overlay = top.copy()
    overlay[occ] = (0.45 * overlay[occ] + 0.55 * np.array([230, 30, 30])).astype(np.uint8)
    path = _demo_path(world, occ, pose)
    if path is not None:
        overlay[path[:, 0], path[:, 1]] = (255, 230, 0)
    ids = render_ids(scene, world.top_camera, extra_objects=(drone,))
    files = {
        "top.png": top, "fpv.png": rgb, "fpv_depth.png": colorize_depth(depth, 5.0),
        "occupancy.png": overlay, "ids.png": _id_colours(ids),
    }
    for name, img in files.items():
        cv2.imwrite(str(out / name), np.ascontiguousarray(img[..., ::-1]))
    (out / "scene.json").write_text(json.dumps(scene.model_dump(mode="json"), indent=1))
    print(f"{args.kind} seed {args.seed}: {len(scene.objects)} objects, {len(scene.walls)} walls; "
          f"drone at ({pose[0]:.2f}, {pose[1]:.2f}, {pose[2]:.2f}) yaw {math.degrees(pose[3]):.0f} deg")
    for name in [*files, "scene.json"]:
        print(f"  wrote {out / name}")
    return 0


def _demo_path(world: SimWorld, occ: np.ndarray, pose: np.ndarray):
    (rc,), _ = world.top_camera.project(np.array([[pose[0], pose[1], 0.0]]))
    s = tuple(int(round(v)) for v in rc)
    free = ~occ
    if not (0 <= s[0] < occ.shape[0] and 0 <= s[1] < occ.shape[1]) or not free[s]:
        return None
    from scipy import ndimage
    labels, _ = ndimage.label(free, structure=np.ones((3, 3)))
    reach = np.argwhere(labels == labels[s])
    g = tuple(reach[np.argmax(np.hypot(*(reach - np.array(s)).T))])
    return astar(free, s, g, clearance=clearance_px(occ), clearance_weight=2.0)


def _id_colours(ids: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(0)
    pal = rng.integers(40, 255, (512, 3)).astype(np.uint8)
    img = pal[np.mod(ids, 512)]
    img[ids == -1] = (30, 30, 30)
    img[ids == -2] = (200, 200, 200)
    img[ids == -3] = (0, 0, 0)
    return img
