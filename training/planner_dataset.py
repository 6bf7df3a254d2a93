"""Planner datasets: A* labels on generated scenes (``agentic-diffusion dataset build --planner topview|fpv``).

Deterministic from a seed: sample i of a split comes from scene seed ``SPLIT_SCENE_SEED[split] + i // per_scene``
(``training.scenes.training_scene``) and an RNG seeded with (seed, split, i // per_scene); train, val and test
never share a scene. Split sizes are the paper's (10,000 / 1,500 / 1,647). Each split is one
``DIR/PLANNER/SPLIT.npz``:

    images     (N, H, W, 3) uint8   conditioning RGB
    depth      (N, H, W) float16    metres (FPV only)
    start      (N, 2) float32       start pixel (row, col)
    goal       (N, 2) float32       goal pixel (row, col)
    traj       (N, H, W) bool       trajectory mask (label path, dilated)
    occupancy  (N, H, W) bool       inflated obstacles in the image plane (validity checks and metrics)
    path_flat, path_offsets         the A* label paths in pixels, ragged: path i = flat[off[i]:off[i+1]]
    scene_seed (N,) int64
    + planner-specific arrays (FPV: pose, goal_world, world paths) documented in training/fpv_samples.py

The data directory is not committed (``DIR/.gitignore`` ignores everything in it).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from planners.config import PlannerConfig
from planners.masks import endpoint_masks_torch, to_signed
from training.scenes import ARENA_SEED_DIGITS, MAP_STYLE_SEED_BASE

SPLITS = {"train": 10_000, "val": 1_500, "test": 1_647}
SPLIT_SCENE_SEED = {"train": 0, "val": 1_000_000, "test": 2_000_000}
SPLIT_ID = {"train": 0, "val": 1, "test": 2}
MAP_STYLE_SAMPLES_PER_SCENE = 8  # a grid map holds many more distinct routes than a house; and costs more to draw


class DatasetError(RuntimeError):
    """A dataset that is missing or does not match what was asked for (the message says how to build it)."""


# ---- loading ---------------------------------------------------------------------------------------------
@dataclass
class PlannerSplit:
    images: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    traj: np.ndarray
    occupancy: np.ndarray
    path_flat: np.ndarray
    path_offsets: np.ndarray
    scene_seed: np.ndarray
    depth: np.ndarray | None = None
    extras: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.images)

    @property
    def shape(self) -> tuple[int, int]:
        return self.images.shape[1:3]

    def path(self, i: int) -> np.ndarray:
        return self.path_flat[self.path_offsets[i]:self.path_offsets[i + 1]].astype(float)

    def image_input(self, idx) -> np.ndarray:
        """(B, H, W, C) float32: RGB 0..255, plus depth in metres as a 4th channel when present."""
        rgb = self.images[idx].astype(np.float32)
        if self.depth is None:
            return rgb
        return np.concatenate([rgb, self.depth[idx].astype(np.float32)[..., None]], -1)

    def x0(self, idx, cfg: PlannerConfig) -> torch.Tensor:
        """(B, 3, H, W) float32 clean masks in [-1, 1]: start disc, goal disc, trajectory."""
        ends = endpoint_masks_torch(torch.from_numpy(self.start[idx]), torch.from_numpy(self.goal[idx]),
                                    self.shape, cfg.endpoint_radius_px)
        traj = to_signed(torch.from_numpy(self.traj[idx]))[:, None]
        return torch.cat([ends, traj], 1)


def split_path(root: str | Path, planner: str, split: str) -> Path:
    return Path(root) / planner / f"{split}.npz"


def load_split(root: str | Path, planner: str, split: str, limit: int | None = None) -> PlannerSplit:
    path = split_path(root, planner, split)
    if not path.exists():
        raise DatasetError(f"no {planner} {split} split at {path}; build it with "
                           f"`agentic-diffusion dataset build --planner {planner} --out {root}`")
    z = np.load(path, allow_pickle=False)
    n = len(z["images"]) if limit is None else min(limit, len(z["images"]))
    off = z["path_offsets"][:n + 1]
    core = {"images", "start", "goal", "traj", "occupancy", "path_flat", "path_offsets", "scene_seed", "depth",
            "meta_json"}
    extras = {k: z[k] for k in z.files if k not in core}
    return PlannerSplit(
        images=z["images"][:n], start=z["start"][:n], goal=z["goal"][:n], traj=z["traj"][:n],
        occupancy=z["occupancy"][:n], path_flat=z["path_flat"][:off[-1]], path_offsets=off,
        scene_seed=z["scene_seed"][:n], depth=z["depth"][:n] if "depth" in z.files else None,
        extras={k: (v[:n] if len(v) == len(z["images"]) else v) for k, v in extras.items()},
        meta=json.loads(str(z["meta_json"])))


def save_split(path: Path, samples: list[dict], meta: dict) -> None:
    """samples: dicts with image, start, goal, traj, occupancy, path (K,2), scene_seed [, depth, extras...]."""
    path.parent.mkdir(parents=True, exist_ok=True)
    (path.parent.parent / ".gitignore").write_text("# planner datasets and training runs: rebuilt from seeds\n*\n")
    paths = [np.asarray(s["path"], np.int16) for s in samples]
    arrays = {
        "images": np.stack([s["image"] for s in samples]).astype(np.uint8),
        "start": np.array([s["start"] for s in samples], np.float32),
        "goal": np.array([s["goal"] for s in samples], np.float32),
        "traj": np.stack([s["traj"] for s in samples]).astype(bool),
        "occupancy": np.stack([s["occupancy"] for s in samples]).astype(bool),
        "path_flat": np.concatenate(paths),
        "path_offsets": np.concatenate([[0], np.cumsum([len(p) for p in paths])]).astype(np.int64),
        "scene_seed": np.array([s["scene_seed"] for s in samples], np.int64),
        "meta_json": np.array(json.dumps(meta)),
    }
    if "depth" in samples[0]:
        arrays["depth"] = np.stack([s["depth"] for s in samples]).astype(np.float16)
    for k in samples[0].get("extras", {}):
        vals = [s["extras"][k] for s in samples]
        if k.endswith("_ragged"):  # variable-length (K_i, D) arrays
            arrays[k + "_flat"] = np.concatenate(vals).astype(np.float32)
            arrays[k + "_offsets"] = np.concatenate([[0], np.cumsum([len(v) for v in vals])]).astype(np.int64)
        else:
            arrays[k] = np.stack(vals)
    np.savez_compressed(path, **arrays)


# ---- building --------------------------------------------------------------------------------------------
def build_split(planner: str, split: str, n: int, *, seed: int = 0, out: str | Path = "data",
                progress: bool = True, map_style_fraction: float = 0.0, **kw) -> Path:
    """Build ``n`` samples of one split and save them; returns the file path.

    ``map_style_fraction`` of them (top view only) come from grid-map scenes (``training.scenes``), stored after
    the house/arena samples, which are exactly the first ones a build without map styles would draw.
    """
    if planner == "topview":
        from training.topview_samples import SAMPLES_PER_SCENE, build_scene_samples
    elif planner == "fpv":
        from training.fpv_samples import SAMPLES_PER_SCENE, build_scene_samples
    else:
        raise DatasetError(f"unknown planner {planner!r}; use topview or fpv")
    if not 0.0 <= map_style_fraction < 1.0 or (map_style_fraction and planner != "topview"):
        raise DatasetError(f"map_style_fraction must be in [0, 1) and only for the top view, got "
                           f"{map_style_fraction} for {planner}")
    n_styles = round(n * map_style_fraction)
    t0 = time.time()
    bar = tqdm(total=n, desc=f"{planner} {split}", disable=not progress, mininterval=2.0, dynamic_ncols=True)
    samples, scenes, failed = _draw_samples(build_scene_samples, split, n - n_styles, seed, 0, SAMPLES_PER_SCENE,
                                            bar, kw)
    style_samples, style_scenes, style_failed = _draw_samples(
        build_scene_samples, split, n_styles, seed, MAP_STYLE_SEED_BASE, MAP_STYLE_SAMPLES_PER_SCENE, bar, kw)
    bar.close()
    failed_scenes = failed + style_failed
    meta = {"planner": planner, "split": split, "n": n, "seed": seed, "scenes": scenes,
            "first_scene_seed": SPLIT_SCENE_SEED[split], "samples_per_scene": SAMPLES_PER_SCENE,
            "map_style_fraction": map_style_fraction, "n_map_style_samples": n_styles,
            "map_style_scenes": style_scenes, "map_style_samples_per_scene": MAP_STYLE_SAMPLES_PER_SCENE,
            "first_map_style_scene_seed": SPLIT_SCENE_SEED[split] + MAP_STYLE_SEED_BASE,
            "seconds": round(time.time() - t0, 1), "arena_seed_digits": list(ARENA_SEED_DIGITS),
            "failed_scenes": failed_scenes[:50], "n_failed_scenes": len(failed_scenes),
            **{k: v for k, v in kw.items() if isinstance(v, (int, float, str))}}
    path = split_path(out, planner, split)
    save_split(path, samples + style_samples, meta)
    return path


def _draw_samples(build_scene_samples, split: str, n: int, seed: int, seed_offset: int, per_scene: int, bar,
                  kw: dict) -> tuple[list[dict], int, list]:
    """``n`` samples from the scene seeds ``SPLIT_SCENE_SEED[split] + seed_offset + i``, i = 0, 1, ..."""
    samples: list[dict] = []
    scene_i, failed_scenes = 0, []
    while len(samples) < n:
        scene_seed = SPLIT_SCENE_SEED[split] + seed_offset + scene_i
        rng = np.random.default_rng([seed, SPLIT_ID[split], seed_offset + scene_i])
        try:
            new = build_scene_samples(scene_seed, rng, min(per_scene, n - len(samples)), **kw)
        except (ValueError, RuntimeError) as e:  # a scene the generator cannot make: skip it, deterministically
            failed_scenes.append((scene_seed, f"{type(e).__name__}: {e}"))
            new = []
        samples.extend(new)
        bar.update(len(new))
        scene_i += 1
        if scene_i > 20 * n + 100:
            raise DatasetError(f"could not draw {n} valid samples (got {len(samples)}) from scene seeds "
                               f"{SPLIT_SCENE_SEED[split] + seed_offset}...; check the scene generator")
    return samples, scene_i, failed_scenes


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--planner", choices=["topview", "fpv"], default="topview")
    p.add_argument("--out", default="data", help="dataset root; files go to OUT/PLANNER/SPLIT.npz (default ./data)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--splits", default="train,val,test", help="comma-separated subset of train,val,test")
    p.add_argument("--scale", type=float, default=1.0, help="multiply the paper's split sizes (e.g. 0.01 to smoke-test)")
    p.add_argument("--n", type=int, default=None, help="samples in each split built (overrides --scale)")
    p.add_argument("--map-styles", type=float, default=0.0, metavar="FRACTION",
                   help="top view: this fraction of each split from grid-map scenes (maze, rooms, warehouse, "
                        "cave), stored after the house/arena samples (default 0: houses and arenas only)")
    p.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    splits = [s.strip() for s in args.splits.split(",") if s.strip()]
    bad = [s for s in splits if s not in SPLITS]
    if bad:
        print(f"error: unknown split(s) {bad}; choose from {list(SPLITS)}")
        return 2
    if args.scale <= 0:
        print(f"error: --scale must be > 0, got {args.scale}")
        return 2
    if args.n is not None and args.n <= 0:
        print(f"error: --n must be > 0, got {args.n}")
        return 2
    for s in splits:
        n = args.n if args.n is not None else max(1, round(SPLITS[s] * args.scale))
        try:
            path = build_split(args.planner, s, n, seed=args.seed, out=args.out, progress=not args.no_progress,
                               map_style_fraction=args.map_styles)
        except DatasetError as e:
            print(f"error: {e}")
            return 2
        print(f"wrote {n} {args.planner} {s} samples to {path}")
    return 0
