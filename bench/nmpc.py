"""``agentic-diffusion bench nmpc``: the NMPC in closed loop with the simulated plant, on a simulated clock.

Side by side in one run:
1. solve time per step of the real-time solver (RTI + HPIPM, compiled) and of IPOPT on the same OCP;
2. tracking error on a lemniscate in a 3 × 3 m arena at 0.5 and 1.0 m/s (Euclidean distance from the vehicle
   to the nearest point of the reference path, every control step);
3. turns in place (a 5 cm path in the new heading, as ``look_towards`` flies them) of 30 to 180 deg: time to
   within 8 deg and the error left after 6 s;
4. a clutter suite of seeded cylinder fields whose straight reference path runs near or through obstacles:
   goal-reached rate, penetrations (vehicle sphere intersecting a cylinder), minimum clearance, stalls and
   escapes — with the deadlock escape on (ours) and off (the paper's NMPC).

Writes a table to stdout, JSON to ``bench/results/nmpc.json`` and a PNG to ``bench/results/nmpc.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
PERIOD = 0.01  # 100 Hz control, as on the vehicle


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, default=RESULTS / "nmpc.json", help="where to write the metrics")
    parser.add_argument("--png", type=Path, default=RESULTS / "nmpc.png", help="where to write the plot")
    parser.add_argument("--quick", action="store_true", help="a few seconds per part (smoke run)")
    parser.add_argument("--scenes", type=int, default=None, help="clutter scenes (default 50, quick 6)")
    parser.add_argument("--seed", type=int, default=0, help="base seed of scenes and wind")


# ---- scenarios ----------------------------------------------------------------------------------------------

def lemniscate(a: float = 1.3, z: float = 1.0, n: int = 600) -> np.ndarray:
    """Lemniscate of Bernoulli (n, 3) with half-width a [m] (fits a 3 × 3 m arena for a ≤ 1.5)."""
    th = np.linspace(0.0, 2 * np.pi, n)
    d = 1.0 + np.sin(th) ** 2
    return np.stack([a * np.cos(th) / d, a * np.sin(th) * np.cos(th) / d, np.full(n, z)], axis=1)


def _passable(start, goal, cyl: np.ndarray, clearance: float, half: float = 1.9, res: float = 0.05) -> bool:
    """Grid search: does a path exist for a disk of radius ``clearance`` from start to goal?"""
    from collections import deque

    n = int(2 * half / res) + 1
    xs = np.linspace(-half, half, n)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    free = np.ones((n, n), bool)
    for cx, cy, r, _ in cyl:
        free &= np.hypot(X - cx, Y - cy) > r + clearance
    ij = lambda p: (int(round((p[0] + half) / res)), int(round((p[1] + half) / res)))  # noqa: E731
    s, g = ij(start), ij(goal)
    if not (free[s] and free[g]):
        return False
    seen = np.zeros_like(free)
    seen[s] = True
    q = deque([s])
    while q:
        i, j = q.popleft()
        if (i, j) == g:
            return True
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            a, b = i + di, j + dj
            if 0 <= a < n and 0 <= b < n and free[a, b] and not seen[a, b]:
                seen[a, b] = True
                q.append((a, b))
    return False


def clutter_scene(seed: int, inflation: float) -> dict:
    """A seeded cylinder field in a 3.8 × 3.8 m arena with a straight start→goal reference at 1 m height.

    2-3 cylinders are centred within 0.12 m of the reference line (the path runs through them), 2-5 more
    lie anywhere; start and goal are kept clear, and the scene is resampled until a disk of the vehicle
    radius + 5 cm can pass from start to goal (so every scene is solvable).
    """
    rng = np.random.default_rng(10_000 + seed)
    for _ in range(200):
        ang = rng.uniform(-0.5, 0.5)
        start = np.array([-1.45 * math.cos(ang), -1.45 * math.sin(ang) + rng.uniform(-0.3, 0.3), 1.0])
        goal = np.array([1.45 * math.cos(ang), 1.45 * math.sin(ang) + rng.uniform(-0.3, 0.3), 1.0])
        d = goal - start
        L = float(np.linalg.norm(d[:2]))
        u = d[:2] / L
        nrm = np.array([-u[1], u[0]])
        cyl = []
        for _k in range(rng.integers(2, 4)):
            along = rng.uniform(0.3, 0.8) * L if not cyl else rng.uniform(0.25, 0.8) * L
            off = rng.uniform(-0.12, 0.12)
            c = start[:2] + along * u + off * nrm
            cyl.append((c[0], c[1], rng.uniform(0.12, 0.25), rng.uniform(1.4, 2.5)))
        for _k in range(rng.integers(2, 6)):
            c = rng.uniform(-1.6, 1.6, 2)
            cyl.append((c[0], c[1], rng.uniform(0.1, 0.22), rng.uniform(1.4, 2.5)))
        cyl = np.array(cyl)
        clear_sg = min(np.min(np.hypot(cyl[:, 0] - p[0], cyl[:, 1] - p[1]) - cyl[:, 2]) for p in (start, goal))
        if clear_sg < inflation + 0.25:
            continue
        if not _passable(start, goal, cyl, clearance=0.18 + 0.05):
            continue
        waypoints = np.linspace(start, goal, 12)
        return {"seed": seed, "start": start, "goal": goal, "cylinders": cyl, "waypoints": waypoints}
    raise RuntimeError(f"could not sample a passable clutter scene for seed {seed}")


# ---- runs ---------------------------------------------------------------------------------------------------

def _plant(params, seed, cylinders=None):
    from sim.vehicle import PlantConfig, SimulatedQuadrotor

    return SimulatedQuadrotor(params, PlantConfig(), seed=seed, cylinders=cylinders)


def track_lemniscate(params, speed: float, solver: str, seed: int, t_max: float | None = None) -> dict:
    from control.closed_loop import run_closed_loop
    from control.nmpc import NMPCConfig, NMPCController
    from control.quadrotor import hover_state
    from control.reference import ArcLengthPath

    wp = lemniscate()
    path = ArcLengthPath(wp)
    ctrl = NMPCController(params, NMPCConfig(speed=speed), solver=solver)
    ctrl.set_path(wp)
    plant = _plant(params, seed)
    yaw0 = math.atan2(wp[1, 1] - wp[0, 1], wp[1, 0] - wp[0, 0])
    plant.reset(hover_state(wp[0], yaw0))
    t_end = path.length / speed + 5.0 if t_max is None else t_max
    res = run_closed_loop(ctrl, plant, period=PERIOD, t_end=t_end,
                          done=lambda t, x: t > 2.0 and np.linalg.norm(x[:3] - wp[-1]) < 0.1)
    err = np.array([path.distance_to(x[:3]) for x in res.x])
    return {"speed": speed, "solver": solver, "err": err, "xy": res.x[:, :3], "solve_ms": res.solve_ms,
            "solve_cpu_ms": res.solve_cpu_ms,
            "ok_rate": float(res.ok.mean()), "exit": res.exit, "t_end": float(res.t[-1]), "path": wp,
            "statuses": res.statuses}


def fly_clutter(params, scene: dict, escape: bool, seed: int, speed: float = 0.5) -> dict:
    from control.closed_loop import run_closed_loop
    from control.nmpc import NMPCConfig, NMPCController
    from control.quadrotor import hover_state

    cfg = NMPCConfig(speed=speed, escape=escape)
    ctrl = NMPCController(params, cfg)
    ctrl.set_obstacles([tuple(c) for c in scene["cylinders"]])
    ctrl.set_path(scene["waypoints"])
    plant = _plant(params, seed, cylinders=scene["cylinders"])
    d = scene["goal"] - scene["start"]
    plant.reset(hover_state(scene["start"], math.atan2(d[1], d[0])))
    L = float(np.linalg.norm(d))
    goal = scene["goal"]
    res = run_closed_loop(ctrl, plant, period=PERIOD, t_end=2.5 * L / speed + 10.0,
                          done=lambda t, x: np.linalg.norm(x[:3] - goal) < cfg.goal_tolerance)
    return {"goal": res.exit == "goal", "t": float(res.t[-1]), "contacts": len(plant.contacts),
            "penetrated": plant.collided, "max_depth": max((c.depth for c in plant.contacts), default=0.0),
            "min_clearance": float(plant.min_clearance), "stalls": ctrl.stall_events, "escapes": ctrl.escapes,
            "solve_ms": res.solve_ms, "solve_cpu_ms": res.solve_cpu_ms, "ok_rate": float(res.ok.mean()), "xy": res.x[:, :3],
            "final_path": None if ctrl.path is None else ctrl.path.points}


TURNS_DEG = (30.0, 60.0, 90.0, 120.0, 150.0, 165.0, 170.0, 175.0, 180.0, -170.0)


def turn_in_place(params, turn_deg: float, seed: int, t_end: float = 6.0) -> dict:
    """Hover at 1 m facing +x, then follow a 5 cm path in heading ``turn_deg``: the time until the heading is within
    8 deg of it, and the error left at the end."""
    from control.closed_loop import run_closed_loop
    from control.nmpc import NMPCConfig, NMPCController
    from control.quadrotor import hover_state, yaw_of

    h = math.radians(turn_deg)
    ctrl = NMPCController(params, NMPCConfig())
    ctrl.set_path(np.array([[0.0, 0.0, 1.0], [0.05 * math.cos(h), 0.05 * math.sin(h), 1.0]]))
    plant = _plant(params, seed)
    plant.reset(hover_state((0.0, 0.0, 1.0)))
    res = run_closed_loop(ctrl, plant, period=PERIOD, t_end=t_end)
    err = np.degrees(np.abs([(float(yaw_of(x[6:10])) - h + np.pi) % (2 * np.pi) - np.pi for x in res.x]))
    within = np.flatnonzero(err <= 8.0)
    return {"turn_deg": turn_deg, "time_s": float(res.t[within[0]]) if len(within) else None,
            "final_error_deg": float(err[-1])}


def onboard_step_breakdown(seed: int, legs: int = 2) -> dict:
    """Per-stage wall time of the onboard node's 100 Hz step while it flies 3 m legs through the whole link on the
    simulated clock (in-process node and ground, zenoh): median ms per stage over the steps that ran the NMPC."""
    from drone_link.simulated.drones import start_sim_drone
    from world.scene import Scene

    a, b = np.array([-1.05, -1.05, 1.0]), np.array([1.05, 1.05, 1.0])
    rows, statuses = [], []
    for r in range(legs):
        h = start_sim_drone(Scene(), a, drone_id=f"nmpcbench{os.getpid()}x{r}", clock="sim", seed=seed + r)
        try:
            statuses.append(str(h.client.fly_path(np.stack([a, b]), timeout_s=30).status))
            rows.append(h.node.step_times.rows())
        finally:
            h.stop()
    from drone_link.onboard.step_times import StepTimes

    ms = np.concatenate(rows)
    ms = ms[np.isfinite(ms[:, StepTimes.STAGES.index("solve")])]
    med = dict(zip(StepTimes.STAGES, np.median(ms, axis=0).tolist()))
    total = np.sum(ms[:, :5], axis=1)
    other = total - ms[:, StepTimes.STAGES.index("reference")] - ms[:, StepTimes.STAGES.index("solve")]
    return {"steps": int(len(ms)), "statuses": statuses, "median_ms": med,
            "total_ms_median": float(np.median(total)), "other_ms_median": float(np.median(other)),
            "control_other_ms_median": float(np.median(ms[:, 3] - ms[:, 5] - ms[:, 6]))}


def _pct(a, q):
    return float(np.percentile(a, q)) if len(a) else math.nan


def measure_compile_time(params) -> float:
    """Seconds to generate and compile the QP-data function into an empty cache (what a fresh clone pays)."""
    from control.nmpc import NMPCConfig, NMPCController

    old = os.environ.get("AD_CACHE_DIR")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["AD_CACHE_DIR"] = tmp
        t0 = time.perf_counter()
        NMPCController(params, NMPCConfig())
        dt = time.perf_counter() - t0
    if old is None:
        os.environ.pop("AD_CACHE_DIR", None)
    else:
        os.environ["AD_CACHE_DIR"] = old
    return dt


# ---- main ---------------------------------------------------------------------------------------------------

def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from control.nmpc import NMPCConfig
    from control.quadrotor import QuadrotorParams

    params = QuadrotorParams()
    cfg = NMPCConfig()
    quick = bool(args.quick)
    n_scenes = args.scenes if args.scenes is not None else (6 if quick else 50)

    load0 = os.getloadavg()
    compile_s = measure_compile_time(params)

    # 1 + 2: lemniscate with RTI at two speeds, IPOPT at 0.5 m/s on the same scenario
    lem = {}
    for speed in (0.5, 1.0):
        lem[speed] = track_lemniscate(params, speed, "rti", args.seed, t_max=4.0 if quick else None)
    ipopt = track_lemniscate(params, 0.5, "ipopt", args.seed, t_max=2.0 if quick else 12.0)

    # 3: turns in place
    turn_set = (30.0, 180.0) if quick else TURNS_DEG
    turns = [turn_in_place(params, d, args.seed) for d in tqdm(turn_set, desc="turns")]
    turned = [t for t in turns if t["final_error_deg"] <= 8.0]

    # 4: clutter suite, escape on (ours) and off (paper)
    scenes = [clutter_scene(args.seed + i, cfg.obstacle.inflation) for i in range(n_scenes)]
    ours, paper = [], []
    for sc in tqdm(scenes, desc="clutter (escape on)"):
        ours.append(fly_clutter(params, sc, True, args.seed + sc["seed"]))
    for sc in tqdm(scenes, desc="clutter (escape off)"):
        paper.append(fly_clutter(params, sc, False, args.seed + sc["seed"]))

    # 5: one onboard step, stage by stage, through the whole link
    breakdown = onboard_step_breakdown(args.seed, legs=1 if quick else 3)

    rt_all = np.concatenate([lem[0.5]["solve_ms"], lem[1.0]["solve_ms"], *[r["solve_ms"] for r in ours]])
    ip = ipopt["solve_ms"]
    rt_cpu = np.concatenate([lem[0.5]["solve_cpu_ms"], lem[1.0]["solve_cpu_ms"], *[r["solve_cpu_ms"] for r in ours]])
    ip_cpu = ipopt["solve_cpu_ms"]

    def suite(runs):
        return {
            "goal_rate": float(np.mean([r["goal"] for r in runs])),
            "penetrations": int(sum(r["penetrated"] for r in runs)),
            "contact_steps": int(sum(r["contacts"] for r in runs)),
            "max_depth_m": float(max(r["max_depth"] for r in runs)),
            "min_clearance_m": float(min(r["min_clearance"] for r in runs)),
            "stalls": int(sum(r["stalls"] for r in runs)),
            "escapes": int(sum(r["escapes"] for r in runs)),
            "runs_with_stall": int(sum(r["stalls"] > 0 for r in runs)),
            "mean_time_s": float(np.mean([r["t"] for r in runs])),
        }

    s_ours, s_paper = suite(ours), suite(paper)
    metrics = {
        "rt_solve_ms_median": _pct(rt_all, 50), "rt_solve_ms_p95": _pct(rt_all, 95),
        "rt_solve_ms_p99": _pct(rt_all, 99), "rt_solve_ms_max": float(rt_all.max()),
        "ipopt_solve_ms_median": _pct(ip, 50), "ipopt_solve_ms_p95": _pct(ip, 95), "ipopt_solve_ms_p99": _pct(ip, 99),
        "rt_speedup_vs_ipopt_median": _pct(ip, 50) / _pct(rt_all, 50),
        "rt_solve_cpu_ms_median": _pct(rt_cpu, 50), "rt_solve_cpu_ms_p95": _pct(rt_cpu, 95),
        "rt_solve_cpu_ms_p99": _pct(rt_cpu, 99), "ipopt_solve_cpu_ms_median": _pct(ip_cpu, 50),
        "ipopt_solve_cpu_ms_p99": _pct(ip_cpu, 99),
        "rt_solve_ms_median_lemniscate_0p5": _pct(lem[0.5]["solve_ms"], 50),
        "ipopt_ok_rate": ipopt["ok_rate"],
        "rt_ok_rate": float(np.mean([lem[0.5]["ok_rate"], lem[1.0]["ok_rate"]] + [r["ok_rate"] for r in ours])),
        "tracking_error_mean_m_0p5": float(lem[0.5]["err"].mean()), "tracking_error_max_m_0p5": float(lem[0.5]["err"].max()),
        "tracking_error_mean_m_1p0": float(lem[1.0]["err"].mean()), "tracking_error_max_m_1p0": float(lem[1.0]["err"].max()),
        "tracking_error_mean_m_ipopt_0p5": float(ipopt["err"].mean()),
        "turn_success_rate": len(turned) / len(turns),
        "turn_time_s_median": _pct([t["time_s"] for t in turned], 50) if turned else None,
        "turn_time_s_max": max(t["time_s"] for t in turned) if turned else None,
        "turn_final_error_deg_max": max(t["final_error_deg"] for t in turns),
        "clutter_scenes": n_scenes,
        "clutter_goal_rate": s_ours["goal_rate"], "clutter_penetrations": s_ours["penetrations"],
        "clutter_min_clearance_m": s_ours["min_clearance_m"], "clutter_stalls": s_ours["stalls"],
        "clutter_escapes": s_ours["escapes"], "clutter_runs_with_stall": s_ours["runs_with_stall"],
        "clutter_mean_time_s": s_ours["mean_time_s"],
        "clutter_goal_rate_no_escape": s_paper["goal_rate"], "clutter_penetrations_no_escape": s_paper["penetrations"],
        "clutter_min_clearance_m_no_escape": s_paper["min_clearance_m"], "clutter_stalls_no_escape": s_paper["stalls"],
        "codegen_compile_s": compile_s,
        "rt_speedup_vs_ipopt_cpu_median": _pct(ip_cpu, 50) / _pct(rt_cpu, 50),
        "step_ms_reference": breakdown["median_ms"]["reference"], "step_ms_solve": breakdown["median_ms"]["solve"],
        "step_ms_other": breakdown["other_ms_median"], "step_ms_total": breakdown["total_ms_median"],
        "step_ms_read": breakdown["median_ms"]["read"], "step_ms_publish": breakdown["median_ms"]["publish"],
        "step_ms_watchdog": breakdown["median_ms"]["watchdog"], "step_ms_write": breakdown["median_ms"]["write"],
        "step_ms_nmpc_other": breakdown["control_other_ms_median"],
    }
    config = {
        "quick": quick, "seed": args.seed, "control_hz": 1.0 / PERIOD, "horizon_N": cfg.horizon, "dt": cfg.dt,
        "qp_solver": "hpipm (casadi conic)", "rti_iterations": cfg.rti_iterations, "codegen": cfg.codegen,
        "ipopt_steps": int(len(ip)), "rt_steps": int(len(rt_all)),
        "lemniscate": {"a_m": 1.3, "z_m": 1.0, "t_end_s": {str(k): v["t_end"] for k, v in lem.items()},
                       "exit": {str(k): v["exit"] for k, v in lem.items()}},
        "plant": "sim.vehicle.PlantConfig() defaults (mass x1.06, J x1.1, motor tau 25 ms, drag, OU wind 0.25 m/s)",
        "clutter_speed_mps": 0.5, "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
        "timing": "solve_ms = wall time of one controller step (reference + warm start + QP data + QP); "
                  "CPU ms = CPU time of the same step on its thread (time.thread_time). The machine is shared "
                  "(2 cores, several jobs), so wall-time tails include preemption; stall re-route planning is "
                  "excluded from both",
        "step_breakdown": "step_ms_* = median wall ms per stage of the onboard node's step (OnboardNode.step_times) "
                          "over the steps that ran the NMPC, flying 3 m legs through the whole link on the sim clock: "
                          "reference = progress, stall check, horizon reference, obstacle slots; solve = warm start, "
                          "QP data, QP; other = total - reference - solve, of which read (vehicle reading: the "
                          "mocap and IMU models in the sim), publish (state message; the in-process ground answers "
                          "on the same call), watchdog (commands, geofence, watchdog chain), write (motor command: "
                          "the plant integration in the sim) and nmpc_other (the rest of the controller step)",
        "onboard_step": {k: v for k, v in breakdown.items() if k != "median_ms"} | {"median_ms": breakdown["median_ms"]},
        "loadavg_start": load0, "loadavg_end": os.getloadavg(),
        "tracking_error_definition": "distance from the vehicle to the nearest point of the reference path",
        "penetration_definition": "vehicle sphere (arm_radius 0.18 m) intersects a cylinder, checked at 100 Hz",
    }

    _print_table(metrics, [t["turn_deg"] for t in turns])
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"metrics": metrics, "config": config,
                                     "turns": turns,
                                     "clutter_runs": [{k: v for k, v in r.items() if k not in ("solve_ms", "solve_cpu_ms", "xy", "final_path")}
                                                      for r in ours]}, indent=2))
    _plot(args.png, lem, ip, scenes, ours, paper)
    print(f"wrote {args.json} and {args.png}")
    return 0


def _print_table(m: dict, turns_deg: list[float]) -> None:
    rows = [
        ("solve ms median", f"{m['rt_solve_ms_median']:.2f}", f"{m['ipopt_solve_ms_median']:.2f}", "RT ≤ 2"),
        ("solve ms p95", f"{m['rt_solve_ms_p95']:.2f}", f"{m['ipopt_solve_ms_p95']:.2f}", ""),
        ("solve ms p99", f"{m['rt_solve_ms_p99']:.2f}", f"{m['ipopt_solve_ms_p99']:.2f}", "RT ≤ 5"),
        ("CPU ms median", f"{m['rt_solve_cpu_ms_median']:.2f}", f"{m['ipopt_solve_cpu_ms_median']:.2f}", "RT ≤ 1.2"),
        ("CPU ms p99", f"{m['rt_solve_cpu_ms_p99']:.2f}", f"{m['ipopt_solve_cpu_ms_p99']:.2f}", "RT ≤ 2"),
        ("speed-up (median wall)", f"{m['rt_speedup_vs_ipopt_median']:.1f}x", "1x", ""),
        ("speed-up (median CPU)", f"{m['rt_speedup_vs_ipopt_cpu_median']:.1f}x", "1x", "≥ 12x"),
        ("track err mean 0.5 m/s [m]", f"{m['tracking_error_mean_m_0p5']:.4f}", f"{m['tracking_error_mean_m_ipopt_0p5']:.4f}", "≤ 0.05"),
        ("track err max 0.5 m/s [m]", f"{m['tracking_error_max_m_0p5']:.4f}", "", ""),
        ("track err mean 1.0 m/s [m]", f"{m['tracking_error_mean_m_1p0']:.4f}", "", ""),
        ("track err max 1.0 m/s [m]", f"{m['tracking_error_max_m_1p0']:.4f}", "", ""),
    ]
    print(f"\n{'NMPC':<30}{'RTI+HPIPM':>12}{'IPOPT':>12}{'target':>10}")
    for r in rows:
        print(f"{r[0]:<30}{r[1]:>12}{r[2]:>12}{r[3]:>10}")
    print(f"\nturns in place {', '.join(str(round(t)) for t in turns_deg)} deg: "
          f"{m['turn_success_rate']:.0%} within 8 deg after 6 s, "
          f"time median {m['turn_time_s_median'] or math.nan:.2f} s, max {m['turn_time_s_max'] or math.nan:.2f} s, "
          f"worst final error {m['turn_final_error_deg_max']:.1f} deg")
    print(f"\n{'clutter suite (' + str(m['clutter_scenes']) + ' scenes)':<30}{'escape on':>12}{'escape off':>12}")
    for name, a, b in (
        ("goal reached", f"{m['clutter_goal_rate']:.0%}", f"{m['clutter_goal_rate_no_escape']:.0%}"),
        ("runs with penetration", m["clutter_penetrations"], m["clutter_penetrations_no_escape"]),
        ("min clearance [m]", f"{m['clutter_min_clearance_m']:.3f}", f"{m['clutter_min_clearance_m_no_escape']:.3f}"),
        ("stalls detected", m["clutter_stalls"], m["clutter_stalls_no_escape"]),
        ("escapes (re-routes)", m["clutter_escapes"], 0),
    ):
        print(f"{name:<30}{a!s:>12}{b!s:>12}")
    print("\none onboard step through the link, median wall ms per stage: "
          f"reference {m['step_ms_reference']:.3f}, solve {m['step_ms_solve']:.3f}, other {m['step_ms_other']:.3f} "
          f"(read {m['step_ms_read']:.3f}, publish {m['step_ms_publish']:.3f}, watchdog {m['step_ms_watchdog']:.3f}, "
          f"write {m['step_ms_write']:.3f}, rest of the NMPC step {m['step_ms_nmpc_other']:.3f}); "
          f"total {m['step_ms_total']:.3f}")
    print(f"\ncodegen compile (fresh cache): {m['codegen_compile_s']:.1f} s")


def _plot(png: Path, lem: dict, ipopt_ms: np.ndarray, scenes: list, ours: list, paper: list) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig, axes = plt.subplots(2, 3, figsize=(15, 9.5))
    ax = axes[0, 0]
    ax.plot(lem[0.5]["path"][:, 0], lem[0.5]["path"][:, 1], "k--", lw=1, label="reference path")
    for speed, col in ((0.5, "tab:blue"), (1.0, "tab:orange")):
        ax.plot(lem[speed]["xy"][:, 0], lem[speed]["xy"][:, 1], color=col, lw=1.2, label=f"flown {speed} m/s")
    ax.set_aspect("equal"); ax.set_title("lemniscate tracking (RTI, plant with mismatch + wind)"); ax.legend(fontsize=8)
    ax = axes[0, 1]
    for speed, col in ((0.5, "tab:blue"), (1.0, "tab:orange")):
        e = lem[speed]["err"]
        ax.plot(np.arange(len(e)) * PERIOD, e * 100, color=col, label=f"{speed} m/s (mean {e.mean() * 100:.1f} cm)")
    ax.set_xlabel("t [s]"); ax.set_ylabel("distance to path [cm]"); ax.set_title("tracking error"); ax.legend(fontsize=8)
    ax = axes[0, 2]
    rt = np.concatenate([lem[0.5]["solve_ms"], lem[1.0]["solve_ms"]])
    bins = np.logspace(-0.5, 3, 60)
    ax.hist(rt, bins=bins, alpha=0.7, label="RTI + HPIPM, wall")
    rt_c = np.concatenate([lem[0.5]["solve_cpu_ms"], lem[1.0]["solve_cpu_ms"]])
    ax.hist(rt_c, bins=bins, alpha=0.5, label="RTI + HPIPM, CPU")
    ax.hist(ipopt_ms, bins=bins, alpha=0.6, label="IPOPT, wall")
    ax.set_xscale("log"); ax.set_xlabel("solve time per step [ms]"); ax.set_title("solve time")
    ax.legend(fontsize=8)
    # the clutter scenes that needed an escape first, then any
    order = sorted(range(len(scenes)), key=lambda i: -ours[i]["escapes"])[:3]
    for ax, i in zip(axes[1], order):
        sc = scenes[i]
        for cx, cy, r, _h in sc["cylinders"]:
            ax.add_patch(Circle((cx, cy), r, color="0.4"))
            ax.add_patch(Circle((cx, cy), r + 0.30, fill=False, ls=":", color="0.5"))
        ax.plot(sc["waypoints"][:, 0], sc["waypoints"][:, 1], "k--", lw=1, label="reference")
        ax.plot(paper[i]["xy"][:, 0], paper[i]["xy"][:, 1], color="tab:red", lw=4, alpha=0.5,
                label=f"escape off ({'goal' if paper[i]['goal'] else 'stuck'})")
        ax.plot(ours[i]["xy"][:, 0], ours[i]["xy"][:, 1], color="tab:green", lw=1.5,
                label=f"escape on ({'goal' if ours[i]['goal'] else 'stuck'}, {ours[i]['escapes']} re-routes)")
        ax.plot(*paper[i]["xy"][-1, :2], "x", color="tab:red", ms=9)
        ax.set_xlim(-2, 2); ax.set_ylim(-2, 2); ax.set_aspect("equal")
        ax.set_title(f"clutter seed {sc['seed']}, min clearance {ours[i]['min_clearance']:.2f} m"); ax.legend(fontsize=7)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
