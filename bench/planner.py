"""``agentic-diffusion bench planner``: diffusion planners (DDPM-100 and the fast sampler) vs A*, same queries.

Top view, per query (image, start, goal, inflated occupancy the planner is also given for selection):
  success  = ends within 2 px of start and goal, no path cell in inflated obstacles, length <= 1.5 x A*
  raw      = the same test on the first candidate alone (no selection)
  blind    = the fast sampler with sampling and decoding that ignore the occupancy (an empty map for a network
             conditioned on it, no obstacle inpainting, a decoder blind to it: ``decode_around_obstacles=False``;
             it still checks the result): how much of the success the image alone earns
  onepass  = the fast sampler with all K candidates in one pass (``first_batch=0``), the baseline of the default
             first-batch-then-the-rest sampling
  baseline = with ``--baseline-weights``: those weights' fast sampler on the same queries (same seeds, same
             sampling policy), the side-by-side comparison of new weights with old
  A*       = world.astar.astar with the dataset's clearance cost (what the labels were made with), timed alike
FPV: success in the world (collision-free on the metric grid, ends within 0.2 m of the goal). Both judges live in
bench/judging.py.
It plans as the tools do (``fpv.candidate_tests``: the depth image's obstacle map shapes sampling and decoding,
candidates are checked against the depth and the known obstacle map); ``blind`` samples and decodes from the
images alone and checks against the depth only.

Writes a table, JSON (``--json``, default bench/results/planner_<planner>[_movingai].json) and a PNG grid of
sample plans next to it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from bench.judging import Verdict, judge_px, judge_world
from world.geometry import path_length

RESULTS = Path(__file__).resolve().parent / "results"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--planner", choices=["topview", "fpv"], default="topview")
    p.add_argument("--split", default="test", choices=["train", "val", "test"])
    p.add_argument("--data", default="data", help="dataset root (from `dataset build`)")
    p.add_argument("--weights", default=None, help="weights/checkpoint (default: the committed planners/weights)")
    p.add_argument("--baseline-weights", default=None, metavar="FILE",
                   help="also run these weights' fast sampler on the same queries (the 'baseline' row)")
    p.add_argument("--limit", type=int, default=None, help="first N queries only")
    p.add_argument("--kinds", default=None, metavar="K1,K2",
                   help="dataset queries of these scene kinds only (house, arena, maze, rooms, warehouse, cave)")
    p.add_argument("--per-kind-limit", type=int, default=None, metavar="N",
                   help="the first N queries of each scene kind (after --kinds, before --limit)")
    p.add_argument("--ddpm-limit", type=int, default=None,
                   help="run DDPM-100 on only the first N queries (it is ~20x slower); default: all")
    p.add_argument("--movingai", default=None, nargs="+", metavar="DIR",
                   help="queries on every MovingAI .map file in each DIR (the file name gives its map style)")
    p.add_argument("--pairs-per-map", type=int, default=20)
    p.add_argument("--candidates", type=int, default=None)
    p.add_argument("--first-batch", type=int, default=None,
                   help="candidates in the first pass (default: the planner's; 0: all K at once)")
    p.add_argument("--steps", type=int, default=None, help="fast sampler steps (default: the planner's)")
    p.add_argument("--fast-only", action="store_true",
                   help="the fast sampler (and --baseline-weights) only: no blind, onepass or DDPM rows")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None)
    p.add_argument("--no-progress", action="store_true")


# ---- queries -----------------------------------------------------------------------------------------------
def dataset_queries(data_root: str, planner: str, split: str, limit: int | None, *,
                    kinds: set[str] | None = None, per_kind_limit: int | None = None) -> list[dict]:
    from bench.judging import fpv_query_world
    from training.planner_dataset import load_split
    from training.scenes import scene_kind

    filtered = kinds is not None or per_kind_limit is not None
    d = load_split(data_root, planner, split, limit=None if filtered else limit)
    picked, per_kind = [], {}
    for i in range(len(d)):
        k = scene_kind(d.scene_seed[i])
        if (kinds is None or k in kinds) and (per_kind_limit is None or per_kind.get(k, 0) < per_kind_limit):
            picked.append(i)
            per_kind[k] = per_kind.get(k, 0) + 1
    if kinds is not None and not picked:
        raise ValueError(f"no {split} queries of kinds {sorted(kinds)} in {data_root}; the split has "
                         f"{sorted({scene_kind(s) for s in d.scene_seed})} (map styles need `dataset build "
                         "--map-styles FRACTION`)")
    out = []
    for i in picked[:limit]:
        q = {"id": f"{split}/{i}", "image": d.images[i], "start": d.start[i], "goal": d.goal[i],
             "occupancy": d.occupancy[i], "label_path": d.path(i), "scene_kind": scene_kind(d.scene_seed[i])}
        if d.depth is not None:
            q["depth"] = d.depth[i]
        for k, v in d.extras.items():
            if len(v) == len(d):
                q[k] = v[i]
        if planner == "fpv":
            q["world"] = fpv_query_world(d, i)
        out.append(q)
    return out


def movingai_queries(directories: list[str], size_px: int, pairs_per_map: int, seed: int) -> list[dict]:
    from bench.movingai import map_style_of, map_to_scene, read_map
    from planners.topview import Z_FLIGHT_M
    from sim.render import render_top
    from training.topview_samples import sample_start_goal
    from world.camera import top_camera_for
    from world.occupancy import DEFAULT_INFLATE_M, image_occupancy

    files = [f for d in directories for f in sorted(Path(d).glob("*.map"))]
    if not files:
        raise FileNotFoundError(f"no .map files in {directories}; MovingAI maps come from movingai.com/benchmarks "
                                "(a few ship in tests/bench/data/movingai/public)")
    out = []
    for fi, f in enumerate(files):
        scene = map_to_scene(read_map(f), seed=fi, max_cells=size_px)
        cam = top_camera_for(scene, size_px=size_px)
        image = render_top(scene, cam, seed=seed + fi)
        occ = image_occupancy(scene, cam, z_flight=Z_FLIGHT_M, inflate_m=DEFAULT_INFLATE_M)
        rng = np.random.default_rng([seed, fi])
        for j in range(pairs_per_map):
            sg = sample_start_goal(~occ, rng)
            if sg is None:
                break
            out.append({"id": f"{f.name}/{j}", "image": image, "start": np.array(sg[0], float),
                        "goal": np.array(sg[1], float), "occupancy": occ, "scene_kind": map_style_of(f.name)})
    return out


# ---- metrics -----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class QueryRow:
    """One method on one query: the selected plan's verdict, the first candidate's alone, the plan's latency."""

    id: str
    sel: Verdict
    raw: Verdict
    ms: float
    scene_kind: str | None = None  # dataset queries: house, arena or a map style; MovingAI: the file's style


def summarize(prefix: str, rows: list[QueryRow]) -> dict:
    if not rows:
        return {}
    ok = [r.sel.ok for r in rows]
    ratios = [r.sel.ratio for r in rows if r.sel.ok]
    clears = [r.sel.clear for r in rows if r.sel.ok and r.sel.clear is not None]
    lat = [r.ms for r in rows]
    m = {f"{prefix}_success_rate": float(np.mean(ok)),
         f"{prefix}_raw_success_rate": float(np.mean([r.raw.ok for r in rows])),
         f"{prefix}_length_ratio_median": float(np.median(ratios)) if ratios else None,
         f"{prefix}_length_ratio_p95": float(np.percentile(ratios, 95)) if ratios else None,
         f"{prefix}_min_clearance_median": float(np.median(clears)) if clears else None,
         f"{prefix}_min_clearance_min": float(np.min(clears)) if clears else None,
         f"{prefix}_latency_ms_median": float(np.median(lat)),
         f"{prefix}_latency_ms_p95": float(np.percentile(lat, 95)),
         f"{prefix}_n": len(rows)}
    return m


def per_kind_metrics(prefix: str, rows: list[QueryRow]) -> dict:
    """Flat per-kind keys: {prefix}_success_rate_{kind}, {prefix}_raw_success_rate_{kind}, and for the fast
    sampler the kind's length ratios and query count."""
    m = {}
    for kind_name in sorted({x.scene_kind for x in rows} - {None}):
        sub = [x for x in rows if x.scene_kind == kind_name]
        m[f"{prefix}_success_rate_{kind_name}"] = float(np.mean([x.sel.ok for x in sub]))
        m[f"{prefix}_raw_success_rate_{kind_name}"] = float(np.mean([x.raw.ok for x in sub]))
        if prefix == "fast":
            ratios = [x.sel.ratio for x in sub if x.sel.ok]
            m[f"fast_length_ratio_median_{kind_name}"] = float(np.median(ratios)) if ratios else None
            m[f"fast_length_ratio_p95_{kind_name}"] = float(np.percentile(ratios, 95)) if ratios else None
            m[f"n_queries_{kind_name}"] = len(sub)
    return m


def plot_per_kind(metrics: dict, path: Path, title: str) -> None:
    """Bars: fast success per scene kind / map style, these weights beside the baseline weights if run."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k[len("n_queries_"):] for k in metrics if k.startswith("n_queries_") and k != "n_queries_without_astar_path"]
    x = np.arange(len(kinds))
    fig, ax = plt.subplots(figsize=(1.3 * len(kinds) + 2, 3.2))
    has_base = any(f"baseline_success_rate_{k}" in metrics for k in kinds)
    w = 0.38 if has_base else 0.6
    new = [100 * metrics[f"fast_success_rate_{k}"] for k in kinds]
    ax.bar(x - (w / 2 if has_base else 0), new, w, label="these weights", color="tab:blue")
    if has_base:
        ax.bar(x + w / 2, [100 * metrics.get(f"baseline_success_rate_{k}", np.nan) for k in kinds], w,
               label="baseline weights", color="tab:gray")
    ax.axhline(97, color="tab:red", lw=0.8, ls="--", label="97 %")
    ax.set_xticks(x, [f"{k}\n(n={metrics[f'n_queries_{k}']})" for k in kinds], fontsize=8)
    ax.set_ylim(min(50, *new) - 5, 101)
    ax.set_ylabel("fast success %")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---- the run -----------------------------------------------------------------------------------------------
def run_queries(planner, queries: list[dict], *, kind: str, ddpm_limit: int | None, steps, candidates, seed,
                progress: bool, first_batch: int | None = None, fast_only: bool = False) -> dict:
    from bench.judging import grid_blocked, grid_check
    from planners.fpv import candidate_tests, depth_check
    from training.fpv_samples import label_astar
    from training.topview_samples import label_path
    from world.occupancy import clearance_px

    fast, ddpm, blind, onepass, astar_ms, samples = [], [], [], [], [], []
    n_ddpm = len(queries) if ddpm_limit is None else min(ddpm_limit, len(queries))
    for qi, q in enumerate(tqdm(queries, desc=f"bench {kind}", disable=not progress, mininterval=5)):
        if kind == "fpv":  # A* in the world, from the drone to the goal, on the metric grid
            world = q["world"]
            grid = world.grid
            s, g = grid.world_to_cell(world.position[:2]), grid.world_to_cell(world.goal_xy)
            t0 = time.perf_counter()
            ref = label_astar(grid, s, g)
            astar_ms.append((time.perf_counter() - t0) * 1e3)
            sensed = depth_check(q["depth"], world.camera, world.position)  # the blind row's only test
            tests = candidate_tests(q["depth"], world.camera, world.position, known_check=grid_check(grid),
                                    known_blocked=grid_blocked(grid))
            kw = dict(seed=seed + qi, candidates=candidates, depth=q["depth"], **tests)  # as plan_world plans
        else:
            s, g = tuple(int(v) for v in np.rint(q["start"])), tuple(int(v) for v in np.rint(q["goal"]))
            t0 = time.perf_counter()
            clear = clearance_px(q["occupancy"])  # part of A*'s cost, as the planner's own checks are of its
            ref = label_path(~q["occupancy"], clear, s, g)
            astar_ms.append((time.perf_counter() - t0) * 1e3)
            kw = dict(seed=seed + qi, candidates=candidates, occupancy=q["occupancy"])
            ref_len = path_length(ref) if ref is not None else None
        if ref is None:
            continue
        methods = [("fast", steps, fast)] + ([("ddpm", planner.schedule.T, ddpm)] if qi < n_ddpm else [])
        # blind: sampling and decoding ignore the occupancy (the top view's known map, the FPV's depth map); FPV
        # candidates are then checked against the depth image only (not the obstacles known besides it)
        if not fast_only:
            methods += [("blind", steps, blind), ("onepass", steps, onepass)]
        for name, st, rows in methods:
            mkw = dict(kw, check=sensed) if kind == "fpv" and name == "blind" else kw
            t0 = time.perf_counter()
            res = planner.plan(q["image"], q["start"], q["goal"], steps=st, decode_around_obstacles=name != "blind",
                               first_batch=0 if name == "onepass" else first_batch, **mkw)
            ms = (time.perf_counter() - t0) * 1e3
            raw_path = res.candidates[0].path_px
            chosen = res.path_px if res.success else None
            if kind == "fpv":
                sel, raw = judge_world(chosen, q["world"]), judge_world(raw_path, q["world"])
            else:
                sel, raw = judge_px(chosen, q, ref_len, clear), judge_px(raw_path, q, ref_len, clear)
            rows.append(QueryRow(q["id"], sel, raw, ms, q.get("scene_kind")))
            if name == "fast" and len(samples) < 16:
                samples.append({"q": q, "path": res.path_px, "astar": q.get("label_path") if kind == "fpv" else ref,
                                "ok": sel.ok, "mask": res.masks[0]})
    return {"fast": fast, "ddpm": ddpm, "blind": blind, "onepass": onepass, "astar_ms": astar_ms, "samples": samples}


def plot_samples(samples: list[dict], path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(samples)
    cols = 4
    rows = max(1, int(np.ceil(n / cols)))
    fig, axes = plt.subplots(rows, cols, figsize=(3 * cols, 3 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, s in zip(axes.ravel(), samples):
        q = s["q"]
        ax.imshow(q["image"])
        occ = np.ma.masked_where(~q["occupancy"], q["occupancy"])
        ax.imshow(occ, cmap="Reds", alpha=0.25, vmin=0, vmax=1)
        if s["astar"] is not None:
            a = np.asarray(s["astar"])
            ax.plot(a[:, 1], a[:, 0], "-", color="cyan", lw=1.2, label="A* (label)")
        if len(s["path"]):
            ax.plot(s["path"][:, 1], s["path"][:, 0], "-", color="magenta", lw=1.5, label="diffusion")
        ax.plot(q["start"][1], q["start"][0], "o", color="lime", ms=5)
        ax.plot(q["goal"][1], q["goal"][0], "*", color="yellow", ms=8)
        ax.set_title(f"{q['id']} {'ok' if s['ok'] else 'FAIL'}", fontsize=8)
    axes.ravel()[0].legend(fontsize=6, loc="lower left")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    from planners import load_planner, weights_path

    torch.set_num_threads(max(1, args.threads))
    wpath = Path(args.weights) if args.weights else weights_path(args.planner)
    try:
        planner = load_planner(args.planner, wpath)
    except FileNotFoundError as e:
        print(f"error: {e}")
        return 2
    try:
        if args.movingai:
            if args.planner != "topview":
                print("error: --movingai maps are top-view maps; use --planner topview")
                return 2
            queries = movingai_queries(args.movingai, planner.size, args.pairs_per_map, args.seed)
            if args.limit:
                queries = queries[:args.limit]
        else:
            kinds = {k.strip() for k in args.kinds.split(",") if k.strip()} if args.kinds else None
            queries = dataset_queries(args.data, args.planner, args.split, args.limit, kinds=kinds,
                                      per_kind_limit=args.per_kind_limit)
    except (FileNotFoundError, ValueError, RuntimeError) as e:
        print(f"error: {e}")
        return 2
    # warm up (first call pays for allocations / numba compilation), not timed
    q0 = queries[0]
    planner.plan(q0["image"], q0["start"], q0["goal"], depth=q0.get("depth"))
    from world.astar import astar
    astar(~q0["occupancy"], tuple(int(v) for v in np.rint(q0["start"])), tuple(int(v) for v in np.rint(q0["goal"])))

    r = run_queries(planner, queries, kind=args.planner, ddpm_limit=0 if args.fast_only else args.ddpm_limit,
                    steps=args.steps, candidates=args.candidates, seed=args.seed, progress=not args.no_progress,
                    first_batch=args.first_batch, fast_only=args.fast_only)
    baseline = {}
    if args.baseline_weights:  # the same queries, seeds and sampling policy; only the weights differ
        base = load_planner(args.planner, Path(args.baseline_weights))
        base.plan(q0["image"], q0["start"], q0["goal"], depth=q0.get("depth"))
        rb = run_queries(base, queries, kind=args.planner, ddpm_limit=0, steps=args.steps, candidates=args.candidates,
                         seed=args.seed, progress=not args.no_progress, first_batch=args.first_batch, fast_only=True)
        baseline = {**summarize("baseline", rb["fast"]), **per_kind_metrics("baseline", rb["fast"])}
    metrics = {**summarize("fast", r["fast"]), **summarize("ddpm", r["ddpm"]), **summarize("blind", r["blind"]),
               **summarize("onepass", r["onepass"]), **baseline,
               "astar_latency_ms_median": float(np.median(r["astar_ms"])),
               "astar_latency_ms_p95": float(np.percentile(r["astar_ms"], 95)),
               "n_queries": len(r["fast"]), "n_queries_without_astar_path": len(queries) - len(r["fast"])}
    metrics.update(per_kind_metrics("fast", r["fast"]))  # houses, arenas, map styles
    if r["ddpm"]:
        # same-query comparison: fast on the DDPM subset
        sub = {x.id for x in r["ddpm"]}
        fs = [x for x in r["fast"] if x.id in sub]
        metrics["fast_success_rate_on_ddpm_subset"] = float(np.mean([x.sel.ok for x in fs]))
        metrics["speedup_fast_vs_ddpm"] = metrics["ddpm_latency_ms_median"] / metrics["fast_latency_ms_median"]
    sc = planner.cfg.sampling
    source = " ".join(args.movingai) if args.movingai else f"{args.data}:{args.split}"
    config = {"planner": args.planner, "weights": str(wpath), "source": source, "kinds": args.kinds,
              "per_kind_limit": args.per_kind_limit,
              "limit": args.limit, "ddpm_limit": args.ddpm_limit, "fast_only": args.fast_only,
              "fast_steps": args.steps or sc.fast_steps, "candidates": args.candidates or sc.candidates,
              "first_batch": sc.first_batch if args.first_batch is None else args.first_batch,
              "inpaint_occupancy": sc.inpaint_occupancy, "occupancy_channel": planner.cfg.occupancy_channel,
              "ddpm_steps": planner.schedule.T, "threads": args.threads, "seed": args.seed,
              "baseline_weights": args.baseline_weights,
              "cpu": platform.processor() or platform.machine(), "torch": torch.__version__,
              "load_average_1_5_15_min_at_end": [round(v, 2) for v in os.getloadavg()], "cores": os.cpu_count(),
              "weights_info": planner.info}
    stem = f"planner_{args.planner}" + ("_movingai" if args.movingai else "_" + "_".join(sorted(kinds)) if kinds
                                         else "")
    out = Path(args.json) if args.json else RESULTS / f"{stem}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    failures = [{"id": x.id, "why": x.sel.why, "min_clearance": x.sel.clear, "raw_ok": x.raw.ok}
                for x in r["fast"] if not x.sel.ok][:50]
    out.write_text(json.dumps({"metrics": metrics, "config": config, "fast_failures": failures}, indent=1,
                              default=str))
    png = out.with_suffix(".png")
    if r["samples"]:
        plot_samples(r["samples"], png, f"{args.planner} planner, fast sampler ({config['fast_steps']} steps, "
                                        f"K={config['candidates']}); cyan A*, magenta diffusion")
    kinds_run = [k for k in metrics if k.startswith("n_queries_") and k != "n_queries_without_astar_path"]
    if len(kinds_run) > 1:
        plot_per_kind(metrics, out.with_name(out.stem + "_per_kind.png"),
                      f"{args.planner} planner, fast sampler, per scene kind / map style")
    print(format_table(metrics))
    print(f"\nwrote {out} and {png}")
    return 0


def format_table(m: dict) -> str:
    def f(v, pct=False):
        if v is None:
            return "-"
        return f"{100 * v:.1f} %" if pct else f"{v:.3g}" if isinstance(v, float) else str(v)

    lines = [f"{'method':<10} {'success':>9} {'raw (K=1)':>10} {'len ratio med':>14} {'p95':>6} "
             f"{'min clear':>9} {'lat med ms':>11} {'p95 ms':>8} {'n':>5}"]
    for p in ("fast", "onepass", "ddpm", "blind", "baseline"):
        if f"{p}_n" not in m:
            continue
        lines.append(f"{p:<10} {f(m[p + '_success_rate'], True):>9} {f(m[p + '_raw_success_rate'], True):>10} "
                     f"{f(m[p + '_length_ratio_median']):>14} {f(m[p + '_length_ratio_p95']):>6} "
                     f"{f(m[p + '_min_clearance_median']):>9} {f(m[p + '_latency_ms_median']):>11} "
                     f"{f(m[p + '_latency_ms_p95']):>8} {m[p + '_n']:>5}")
    lines.append(f"{'A*':<10} {'100 %':>9} {'':>10} {'1':>14} {'':>6} {'':>9} "
                 f"{f(m['astar_latency_ms_median']):>11} {f(m['astar_latency_ms_p95']):>8} {m['n_queries']:>5}")
    for key, n_kind in m.items():
        if not key.startswith("n_queries_") or key == "n_queries_without_astar_path":
            continue
        k = key[len("n_queries_"):]
        base = m.get(f"baseline_success_rate_{k}")
        lines.append(f"fast on {k:<10} {f(m['fast_success_rate_' + k], True):>6} "
                     f"{f(m['fast_raw_success_rate_' + k], True):>10} {f(m['fast_length_ratio_median_' + k]):>14} "
                     f"{f(m['fast_length_ratio_p95_' + k]):>6} {'':>9} "
                     f"{'baseline ' + f(base, True) if base is not None else '':>20} {n_kind:>5}")
    return "\n".join(lines)
