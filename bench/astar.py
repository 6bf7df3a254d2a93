"""``agentic-diffusion bench astar``: A* query time on 128 x 128 grids, side by side with scipy's Dijkstra.

Maps: random obstacle fields, and the top-camera occupancy images of generated houses and arenas (the grids
the planners' labels come from). Queries: random free start/goal pairs. For every query the same run times

1. ``world.astar.astar`` (numba kernel) — the target is <= 10 ms per query;
2. ``scipy.sparse.csgraph.dijkstra`` single-source on the same graph (graph built once per map, not timed),
   with and without building the graph (``grid_graph``) per query;
3. the pure-Python A* fallback (on a subset: it is slow),

and checks that A*'s path cost equals Dijkstra's distance. Table on stdout, JSON to ``bench/results/astar.json``,
PNG (per-query time distributions) to ``bench/results/astar.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, default=RESULTS / "astar.json", help="where to write the metrics")
    parser.add_argument("--png", type=Path, default=RESULTS / "astar.png", help="where to write the plot")
    parser.add_argument("--maps", type=int, default=12, help="maps per family")
    parser.add_argument("--queries", type=int, default=20, help="queries per map")
    parser.add_argument("--size", type=int, default=128, help="grid side in cells")
    parser.add_argument("--clearance-weight", type=float, default=2.0, help="A* clearance cost weight")
    parser.add_argument("--python-every", type=int, default=10, help="also time the Python fallback every Nth query")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="3 maps x 5 queries per family")


def _maps(family: str, n: int, size: int, rng: np.random.Generator):
    from sim.generators import generate_arena, generate_house
    from world.camera import top_camera_for
    from world.occupancy import image_occupancy

    for i in range(n):
        if family == "random":
            occ = rng.random((size, size)) < rng.uniform(0.15, 0.35)
            for _ in range(4):  # wall segments so that paths detour
                r, c = rng.integers(size, size=2)
                L = int(rng.integers(size // 4, size // 2))
                if rng.random() < 0.5:
                    occ[r, max(0, c - L):c + L] = True
                else:
                    occ[max(0, r - L):r + L, c] = True
            yield occ
        else:
            scene = generate_house(1000 + i) if family == "house" else generate_arena(1000 + i)
            yield image_occupancy(scene, top_camera_for(scene, size))


def metrics_of(out: dict) -> dict:
    """The flat headline figures of a result (the ``"metrics"`` object every benchmark JSON carries)."""
    m = {"cost_agreement_rate": out["cost_agreement"]["agree"] / max(1, out["cost_agreement"]["checked"]),
         "target_ms_per_query": out["target_ms_per_query"]}
    for family, rows in out["families"].items():
        for method, stats in rows.items():
            if isinstance(stats, dict):
                m[f"{family}_{method}_ms_p50"] = stats["p50_ms"]
                m[f"{family}_{method}_ms_max"] = stats["max_ms"]
    return m


def run(args: argparse.Namespace) -> int:
    from scipy import ndimage
    from scipy.sparse.csgraph import dijkstra

    from world import astar as astar_mod
    from world.astar import astar, grid_graph, path_cost
    from world.occupancy import clearance_px

    if args.quick:
        args.maps, args.queries = 3, 5
    rng = np.random.default_rng(args.seed)
    w = args.clearance_weight
    # warm up (numba compile / cache load) outside the timings
    astar(np.ones((8, 8), bool), (0, 0), (7, 7))
    rows = {}
    agree, checked = 0, 0
    for family in ("random", "house", "arena"):
        t_astar, t_cpu, t_dij, t_dij_build, t_py, lengths = [], [], [], [], [], []
        for occ in _maps(family, args.maps, args.size, rng):
            free = ~occ
            cl = clearance_px(occ)
            labels, n = ndimage.label(free, structure=np.ones((3, 3)))
            if n == 0:
                continue
            big = np.argmax(np.bincount(labels.ravel())[1:]) + 1
            cells = np.argwhere(labels == big)
            G = grid_graph(free, clearance=cl, clearance_weight=w)
            W = free.shape[1]
            for q in range(args.queries):
                s, g = (tuple(int(v) for v in cells[i]) for i in rng.choice(len(cells), 2, replace=False))
                t0, c0 = time.perf_counter(), time.process_time()
                path = astar(free, s, g, clearance=cl, clearance_weight=w)
                t_astar.append(time.perf_counter() - t0)
                t_cpu.append(time.process_time() - c0)
                t0 = time.perf_counter()
                dist = dijkstra(G, indices=s[0] * W + s[1])[g[0] * W + g[1]]
                t_dij.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                G2 = grid_graph(free, clearance=cl, clearance_weight=w)
                dijkstra(G2, indices=s[0] * W + s[1])
                t_dij_build.append(time.perf_counter() - t0)
                checked += 1
                # (labels use 8-neighbourhoods, which may join regions only a corner cut connects: then both
                # report "unreachable", which also counts as agreement)
                if (path is None and not np.isfinite(dist)) or (path is not None and math.isclose(
                        path_cost(path, clearance=cl, clearance_weight=w), dist, rel_tol=1e-9)):
                    agree += 1
                else:
                    print(f"  MISMATCH {family} {s}->{g}: A* {None if path is None else path_cost(path, clearance=cl, clearance_weight=w)} vs Dijkstra {dist}")
                lengths.append(len(path) if path is not None else 0)
                if args.python_every and q % args.python_every == 0:
                    kern = astar_mod._astar_numba
                    astar_mod._astar_numba = None
                    try:
                        t0 = time.perf_counter()
                        astar(free, s, g, clearance=cl, clearance_weight=w)
                        t_py.append(time.perf_counter() - t0)
                    finally:
                        astar_mod._astar_numba = kern
        rows[family] = {name: _stats(v) for name, v in (("astar_numba", t_astar), ("astar_numba_cpu_time", t_cpu),
                                                        ("dijkstra_scipy", t_dij),
                                                        ("dijkstra_scipy_with_graph_build", t_dij_build),
                                                        ("astar_python", t_py))}
        rows[family]["mean_path_cells"] = float(np.mean(lengths)) if lengths else 0.0
        rows[family]["_raw_astar_ms"] = [1e3 * t for t in t_astar]
        rows[family]["_raw_dijkstra_ms"] = [1e3 * t for t in t_dij]

    print(f"A* vs scipy Dijkstra on {args.size}x{args.size} grids, clearance weight {w} "
          f"({args.maps} maps x {args.queries} queries per family)")
    print(f"{'family':<8} {'method':<34} {'mean ms':>9} {'p50 ms':>9} {'p95 ms':>9} {'max ms':>9} {'n':>5}")
    for fam, r in rows.items():
        for name in ("astar_numba", "astar_numba_cpu_time", "dijkstra_scipy", "dijkstra_scipy_with_graph_build",
                     "astar_python"):
            st = r[name]
            if st["n"]:
                print(f"{fam:<8} {name:<34} {st['mean_ms']:9.2f} {st['p50_ms']:9.2f} {st['p95_ms']:9.2f} "
                      f"{st['max_ms']:9.2f} {st['n']:5d}")
    print(f"A* cost == Dijkstra distance on {agree}/{checked} queries "
          "(wall-clock times on a shared machine; *_cpu_time = this process's CPU time)")
    out = {
        "grid": args.size, "clearance_weight": w, "maps_per_family": args.maps, "queries_per_map": args.queries,
        "cost_agreement": {"agree": agree, "checked": checked},
        "target_ms_per_query": 10.0,
        "families": {f: {k: v for k, v in r.items() if not k.startswith("_raw")} for f, r in rows.items()},
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "note": "shared 2-core CPU machine; timings include load from other processes"},
    }
    out = {"metrics": metrics_of(out), **out}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2))
    print(f"wrote {args.json}")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 3.5))
        data, labels = [], []
        for fam, r in rows.items():
            data += [r["_raw_astar_ms"], r["_raw_dijkstra_ms"]]
            labels += [f"{fam}\nA*", f"{fam}\nDijkstra"]
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1), labels)
        ax.axhline(10.0, color="r", ls="--", lw=1, label="10 ms target")
        ax.set_ylabel("ms per query")
        ax.set_yscale("log")
        ax.legend()
        ax.set_title(f"A* (numba) vs scipy Dijkstra, {args.size}x{args.size}")
        fig.tight_layout()
        fig.savefig(args.png, dpi=110)
        print(f"wrote {args.png}")
    except Exception as e:  # plotting is a convenience; the JSON is the result
        print(f"(no plot: {e})")
    return 0 if agree == checked else 1


def _stats(v):
    if not v:
        return {"n": 0}
    a = 1e3 * np.asarray(v)
    return {"n": int(len(a)), "mean_ms": float(a.mean()), "p50_ms": float(np.median(a)),
            "p95_ms": float(np.percentile(a, 95)), "max_ms": float(a.max())}
