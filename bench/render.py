"""``agentic-diffusion bench render``: renderer throughput for training-image generation.

Side by side in one run, on the same pre-generated scenes, with a fresh domain-randomisation draw per image:
top view 64 x 64 and 128 x 128 (houses and arenas), FPV 128 x 85 RGB + depth, instance ids; each with shadows
(the default) and without (the cheap baseline), in one process and in a pool of 2 worker processes (the
machine's 2 cores). Scene generation is not timed. Table on stdout, JSON to ``bench/results/render.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import platform
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, default=RESULTS / "render.json", help="where to write the metrics")
    parser.add_argument("--images", type=int, default=200, help="images per configuration")
    parser.add_argument("--scenes", type=int, default=10, help="distinct scenes per family")
    parser.add_argument("--workers", type=int, default=2, help="processes for the parallel rows")
    parser.add_argument("--quick", action="store_true", help="30 images per configuration")


_SCENES: dict = {}


def _setup(n_scenes: int):
    from sim.generators import generate_arena, generate_house

    _SCENES["house"] = [generate_house(5000 + i) for i in range(n_scenes)]
    _SCENES["arena"] = [generate_arena(5000 + i) for i in range(n_scenes)]
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _render_one(job):
    from sim.generators import ARENA_START_XY
    from sim.render import DomainRandomization, render_fpv, render_ids, render_top
    from world.camera import fpv_camera, top_camera_for

    what, family, size, shadows, i = job
    scenes = _SCENES[family]
    scene = scenes[i % len(scenes)]
    dr = DomainRandomization()
    if what == "top":
        render_top(scene, top_camera_for(scene, size), randomization=dr, seed=i, shadows=shadows)
    elif what == "ids":
        render_ids(scene, top_camera_for(scene, size))
    else:
        rng = np.random.default_rng(i)
        x, y = ARENA_START_XY if family == "arena" else (0.0, 0.0)
        cam = fpv_camera(np.array([x + rng.uniform(-0.3, 0.3), y + rng.uniform(-0.3, 0.3), 1.0]),
                         float(rng.uniform(-math.pi, math.pi)), width=size[0], height=size[1])
        render_fpv(scene, cam, randomization=dr, seed=i, shadows=shadows)
    return 0


def _init_worker(n_scenes):
    _setup(n_scenes)


def metrics_of(out: dict) -> dict:
    """The flat headline figures of a result (the ``"metrics"`` object every benchmark JSON carries): per row,
    wall and CPU milliseconds per image."""
    m = {}
    for r in out["rows"]:
        key = f"{r['view']}_{r['family']}_{r['size']}_{'shadows' if r['shadows'] else 'flat'}_p{r['processes']}"
        m[f"{key}_ms_per_image"] = r["ms_per_image"]
        if r.get("cpu_ms_per_image"):
            m[f"{key}_cpu_ms_per_image"] = r["cpu_ms_per_image"]
    return m


def run(args: argparse.Namespace) -> int:
    if args.quick:
        args.images = 30
    _setup(args.scenes)
    configs = [
        ("top", "house", 64, True), ("top", "house", 64, False), ("top", "arena", 64, True),
        ("top", "house", 128, True), ("top", "arena", 128, True),
        ("fpv", "arena", (128, 85), True), ("fpv", "arena", (128, 85), False), ("fpv", "house", (128, 85), True),
        ("ids", "house", 64, True),
    ]
    for c in configs[:2]:  # warm caches (ray directions, imports)
        _render_one((*c, 0))
    rows = []
    for what, family, size, shadows in configs:
        jobs = [(what, family, size, shadows, i) for i in range(args.images)]
        t0, c0 = time.perf_counter(), time.process_time()
        for j in jobs:
            _render_one(j)
        dt1, cpu1 = time.perf_counter() - t0, time.process_time() - c0
        rows.append(_row(what, family, size, shadows, 1, args.images, dt1, cpu1))
    # parallel: the planner-dataset case (64 x 64 top views) and the FPV dataset case
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    with ctx.Pool(args.workers, initializer=_init_worker, initargs=(args.scenes,)) as pool:
        pool.map(_render_one, [("top", "house", 64, True, i) for i in range(args.workers * 2)])
        for what, family, size in (("top", "house", 64), ("fpv", "arena", (128, 85))):
            jobs = [(what, family, size, True, i) for i in range(args.images * args.workers)]
            t0 = time.perf_counter()
            pool.map(_render_one, jobs, chunksize=8)
            rows.append(_row(what, family, size, True, args.workers, len(jobs), time.perf_counter() - t0))

    print(f"renderer throughput ({args.images} images per row, domain randomisation on)")
    print("(wall-clock ms/img on a shared machine; cpu ms/img = this process's CPU time, i.e. one free core)")
    print(f"{'view':<5} {'scenes':<7} {'size':<8} {'shadows':<8} {'procs':>5} {'ms/img':>8} {'cpu ms':>8} "
          f"{'img/s':>8} {'10k imgs':>9} {'30k imgs':>9}")
    for r in rows:
        cpu = f"{r['cpu_ms_per_image']:8.2f}" if r.get("cpu_ms_per_image") else f"{'-':>8}"
        print(f"{r['view']:<5} {r['family']:<7} {r['size']:<8} {str(r['shadows']):<8} {r['processes']:>5} "
              f"{r['ms_per_image']:8.2f} {cpu} {r['images_per_s']:8.1f} {r['minutes_for_10k']:8.1f}m "
              f"{r['minutes_for_30k']:8.1f}m")
    out = {"rows": rows, "images_per_row": args.images, "scenes_per_family": args.scenes,
           "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                       "note": "shared 2-core CPU machine; other engineers' jobs ran at the same time"}}
    out = {"metrics": metrics_of(out), **out}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2))
    print(f"wrote {args.json}")
    return 0


def _row(what, family, size, shadows, procs, n, dt, cpu=None):
    ips = n / dt
    return {"view": what, "family": family, "size": "x".join(map(str, size)) if isinstance(size, tuple) else
            f"{size}x{size}", "shadows": shadows, "processes": procs, "images": n, "seconds": dt,
            "ms_per_image": 1e3 * dt / n, "images_per_s": ips, "minutes_for_10k": 1e4 / ips / 60,
            "minutes_for_30k": 3e4 / ips / 60, "cpu_ms_per_image": None if cpu is None else 1e3 * cpu / n}
