"""``agentic-diffusion bench fc``: the NMPC flying through Betaflight 4.6 SITL vs straight into the motors.

Side by side in one run, on the same scenarios as ``bench nmpc`` (imported from it: the lemniscate at 0.5 m/s and
the seeded clutter suite):

* **direct**: NMPC motor thrusts into the plant on a simulated clock (``bench.nmpc.track_lemniscate`` /
  ``fly_clutter``, exactly what ``bench nmpc`` runs);
* **sitl**: the same NMPC at 100 Hz on the wall clock, its solution mapped to ACRO sticks by
  :class:`~drone_link.vehicles.betaflight.adapter.BetaflightVehicleAdapter` (collective thrust + body rates from the first
  predicted step), Betaflight's rate PIDs and mixer in the SITL, its motor outputs through the motor/ESC model
  into the same plant (``FlightSim``, 1 kHz bridge), the state estimated from motion-capture poses + MSP gyro as
  on the vehicle. One SITL for the whole run: armed once on the floor, then each run starts with the plant
  placed at its start (hovering, motors at hover thrust) and 2 s of hover before the path is given.

Also measured: RC -> motor latency (an RC frame with a throttle step, sent on the floor while armed, to the motor
output crossing half-way to its new value, both on this machine's monotonic clock) and the SITL loop rate (state
packets per second of the bridge, motor replies per packet, Betaflight's PID cycle time over MSP).

Writes a table to stdout, JSON to ``bench/results/fc.json`` (rewritten after every run with ``"partial": true``
until the end) and a PNG to ``bench/results/fc.png``. Real time: ~10 min for 50 scenes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np

from bench.nmpc import PERIOD, clutter_scene, fly_clutter, lemniscate, track_lemniscate

RESULTS = Path(__file__).resolve().parent / "results"
SPEED = 0.5
HOVER_S = 2.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, default=RESULTS / "fc.json", help="where to write the metrics")
    parser.add_argument("--png", type=Path, default=RESULTS / "fc.png", help="where to write the plot")
    parser.add_argument("--scenes", type=int, default=50, help="clutter scenes (default 50)")
    parser.add_argument("--seed", type=int, default=0, help="base seed of scenes and wind (as bench nmpc)")
    parser.add_argument("--no-realtime", action="store_true",
                        help="run the SITL-side control loop at normal priority (default: SCHED_FIFO where "
                             "permitted, as the onboard node's --realtime)")
    parser.add_argument("--latency-steps", type=int, default=30, help="throttle steps for the RC -> motor latency")


def _say(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


class SitlFlyer:
    """One FlightSim + adapter + NMPC, flown in a 100 Hz wall-clock loop that never stops between runs (a stop
    longer than the adapter's 0.3 s would be RX loss to Betaflight)."""

    def __init__(self, params, seed: int) -> None:  # noqa: D107
        from control.nmpc import NMPCConfig, NMPCController
        from drone_link.simulated.flight_sim import FlightSim, FlightSimConfig
        from drone_link.vehicles.betaflight.adapter import BetaflightVehicleAdapter

        self.params = params
        self.cfg = NMPCConfig(speed=SPEED)
        self.ctrl = NMPCController(params, self.cfg)  # compiled before the SITL starts
        self.sim = FlightSim.start(FlightSimConfig(start=(0.0, 0.0, 0.0), seed=seed))
        self.adapter = BetaflightVehicleAdapter.for_sitl(params, self.sim.ports, self.sim.mocap_port)
        self.adapter.wait_for_pose()
        self.t0 = time.monotonic()
        self.u = np.full(4, params.u_min)
        self.solve_ms: list[float] = []
        self.late = 0
        self.steps = 0
        self._next = time.monotonic()

    # ---- the loop ----------------------------------------------------------------------------------------------
    def step(self) -> np.ndarray | None:
        """One control period: read, solve, write, wait for the next tick. Returns the state estimate."""
        if self.adapter.fault:
            raise RuntimeError(self.adapter.fault)
        t = time.monotonic() - self.t0
        x = self.adapter.read(t).state
        if x is not None:
            cmd = self.ctrl.step(t, x)
            self.u = cmd.u
            self.solve_ms.append(cmd.solve_ms)
        self.adapter.write(self.u, t, PERIOD)
        self.steps += 1
        self._next += PERIOD
        wait = self._next - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        else:
            self.late += 1
            self._next = time.monotonic()
        return x

    def fly(self, seconds: float, done=None) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            x = self.step()
            if done is not None and x is not None and done(x):
                return True
        return False

    # ---- phases ------------------------------------------------------------------------------------------------
    def arm(self) -> None:
        ok, why = self.adapter.arm()
        if not ok:
            raise RuntimeError(why)
        self._next = time.monotonic()

    def rc_to_motor_latency(self, steps: int) -> list[float]:
        """Throttle steps on the floor while armed (below lift-off): RC frame sent -> mean motor output half-way
        to its new level. Both clocks are this machine's CLOCK_MONOTONIC (the bridge logs motor changes)."""
        from drone_link.vehicles.betaflight.rc import Sticks

        lat = []
        levels = (1100.0, 1250.0)  # mixer: mean motor 0.105 / 0.254 (thrust well under the weight)
        ad = self.adapter
        for k in range(steps + 1):
            thr = levels[k % 2]
            sticks = Sticks(throttle=thr, arm=True)
            ad._hold_sticks(sticks)
            t_send = time.monotonic()
            ad.rc_link.send(sticks.channels())
            end = time.monotonic() + 0.25
            while time.monotonic() < end:  # keep the link fed as the RC thread would
                ad._hold_sticks(sticks)
                time.sleep(0.01)
            if k == 0:
                continue
            old, new = levels[(k + 1) % 2], thr
            half = 0.055 + 0.945 * ((old + new) / 2 - 1050) / 950
            for t, m in self.sim.motor_log():
                if t >= t_send and (m - half) * (new - old) > 0:
                    lat.append((t - t_send) * 1e3)
                    break
        ad._hold_sticks(Sticks(throttle=1000, arm=True))
        self._next = time.monotonic()
        return lat

    def take_off(self, xy, z: float = 1.0) -> None:
        p0 = np.array([xy[0], xy[1], 0.0])
        self.ctrl.set_obstacles([])
        self.ctrl.set_path(np.vstack([p0, [xy[0], xy[1], z]]))
        if not self.fly(15.0, done=lambda x: abs(x[2] - z) < 0.05):
            raise RuntimeError("did not take off through Betaflight")
        self.ctrl.set_path(np.array([[xy[0], xy[1], z]]))
        self.fly(HOVER_S)

    def place(self, x0: np.ndarray, cylinders) -> None:
        """Put the plant at x0 (hovering) with the scene's obstacles; fresh state estimate; hover there."""
        from drone_link.vehicles.estimator import MocapStateEstimator

        self.ctrl.set_obstacles([tuple(c) for c in cylinders])
        self.ctrl.set_path(np.array([x0[:3]]))
        self.sim.reset(x0, cylinders=np.asarray(cylinders, float).reshape(-1, 4))
        for _ in range(3):  # poses of the old place still in flight
            self.adapter.write(self.u, time.monotonic() - self.t0, PERIOD)
            time.sleep(PERIOD)
        self.adapter.estimator = MocapStateEstimator()
        self._next = time.monotonic()
        self.fly(HOVER_S)

    def follow(self, waypoints: np.ndarray, t_max: float, done) -> tuple[np.ndarray, bool]:
        """Fly the path; returns the plant's true history rows [t, x (13), mean motor] and whether done."""
        self.sim.history()  # clear: the run starts now
        self.ctrl.set_path(waypoints)
        ok = self.fly(t_max, done=done)
        return self.sim.history(), ok

    def close(self) -> None:
        try:
            self.adapter.close()
        finally:
            self.sim.close()


def _sitl_lemniscate(fl: SitlFlyer) -> dict:
    from control.quadrotor import hover_state
    from control.reference import ArcLengthPath

    wp = lemniscate()
    path = ArcLengthPath(wp)
    yaw0 = math.atan2(wp[1, 1] - wp[0, 1], wp[1, 0] - wp[0, 0])
    fl.place(hover_state(wp[0], yaw0), np.zeros((0, 4)))
    t_start = time.monotonic()
    h, _ = fl.follow(wp, path.length / SPEED + 5.0,
                     done=lambda x: time.monotonic() - t_start > 2.0 and np.linalg.norm(x[:3] - wp[-1]) < 0.1)
    err = np.array([path.distance_to(r[1:4]) for r in h])
    return {"err": err, "xy": h[:, 1:4], "t": h[:, 0] - h[0, 0], "path": wp}


def _sitl_clutter(fl: SitlFlyer, sc: dict) -> dict:
    from control.quadrotor import hover_state

    d = sc["goal"] - sc["start"]
    L = float(np.linalg.norm(d))
    goal, tol = sc["goal"], fl.cfg.goal_tolerance
    fl.place(hover_state(sc["start"], math.atan2(d[1], d[0])), sc["cylinders"])
    t0 = time.monotonic()
    h, _ = fl.follow(sc["waypoints"], 2.5 * L / SPEED + 10.0, done=lambda x: np.linalg.norm(x[:3] - goal) < tol)
    truth = fl.sim.truth()
    dist = np.linalg.norm(h[:, 1:4] - goal, axis=1)
    return {"goal": bool(dist.min() < tol + 0.02), "t": time.monotonic() - t0, "penetrated": bool(truth["collided"]),
            "contacts": int(truth["contacts"]), "min_clearance": float(truth["min_clearance"]),
            "xy": h[:, 1:4]}


def _direct(params, seed: int, scenes: list) -> tuple[dict, list]:
    _say("direct motors: lemniscate at 0.5 m/s (simulated clock)")
    lem = track_lemniscate(params, SPEED, "rti", seed)
    runs = []
    for i, sc in enumerate(scenes):
        r = fly_clutter(params, sc, True, seed + sc["seed"], speed=SPEED)
        runs.append(r)
        _say(f"direct clutter {i + 1}/{len(scenes)} seed {sc['seed']}: {'goal' if r['goal'] else 'NO GOAL'}, "
             f"penetrated {r['penetrated']}, min clearance {r['min_clearance']:.3f} m")
    return lem, runs


def _metrics(lem_d, runs_d, lem_s, runs_s, lat, sitl_stats) -> dict:
    m = {
        "direct_tracking_error_mean_m_0p5": float(lem_d["err"].mean()),
        "direct_tracking_error_max_m_0p5": float(lem_d["err"].max()),
        "direct_clutter_goal_rate": float(np.mean([r["goal"] for r in runs_d])) if runs_d else None,
        "direct_clutter_penetrations": int(sum(r["penetrated"] for r in runs_d)),
        "direct_clutter_min_clearance_m": float(min(r["min_clearance"] for r in runs_d)) if runs_d else None,
        "clutter_scenes_direct": len(runs_d),
    }
    if lem_s is not None:
        m["sitl_tracking_error_mean_m_0p5"] = float(lem_s["err"].mean())
        m["sitl_tracking_error_max_m_0p5"] = float(lem_s["err"].max())
        m["sitl_vs_direct_tracking_ratio"] = m["sitl_tracking_error_mean_m_0p5"] / m["direct_tracking_error_mean_m_0p5"]
    if runs_s:
        m["sitl_clutter_goal_rate"] = float(np.mean([r["goal"] for r in runs_s]))
        m["sitl_clutter_penetrations"] = int(sum(r["penetrated"] for r in runs_s))
        m["sitl_clutter_min_clearance_m"] = float(min(r["min_clearance"] for r in runs_s))
        m["sitl_clutter_mean_time_s"] = float(np.mean([r["t"] for r in runs_s]))
    m["clutter_scenes_sitl"] = len(runs_s)
    if lat:
        m["rc_to_motor_ms_median"] = float(np.median(lat))
        m["rc_to_motor_ms_p90"] = float(np.percentile(lat, 90))
        m["rc_to_motor_samples"] = len(lat)
    m.update(sitl_stats)
    return m


def _write(path: Path, metrics: dict, config: dict, runs_s: list, partial: bool) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"partial": partial, "metrics": metrics, "config": config,
                                "sitl_clutter_runs": [{k: v for k, v in r.items() if k != "xy"} for r in runs_s]},
                               indent=2))


def _sitl_stats(fl: SitlFlyer) -> dict:
    truth = fl.sim.truth()
    st = fl.adapter.telemetry.status
    solve = np.asarray(fl.solve_ms) if fl.solve_ms else np.zeros(1)
    return {"sitl_loop_hz": float(truth["loop_hz"]), "sitl_motor_reply_ratio": float(truth["reply_ratio"]),
            "sitl_pid_cycle_us": int(st.cycle_time_us) if st else None,
            "sitl_control_late_steps": int(fl.late), "sitl_control_steps": int(fl.steps),
            "sitl_solve_ms_median": float(np.median(solve)), "sitl_solve_ms_p99": float(np.percentile(solve, 99))}


def run(args: argparse.Namespace) -> int:
    from control.nmpc import NMPCConfig
    from control.quadrotor import QuadrotorParams
    from drone_link.vehicles.betaflight.sitl import sitl_available

    ok, why = sitl_available()
    if not ok:
        print(f"error: the Betaflight SITL cannot be built here: {why}")
        return 1
    params = QuadrotorParams()
    scenes = [clutter_scene(args.seed + i, NMPCConfig().obstacle.inflation) for i in range(args.scenes)]
    config = {"seed": args.seed, "speed_mps": SPEED, "control_hz": 1.0 / PERIOD, "scenes": args.scenes,
              "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
              "load_average_start": os.getloadavg()[0],
              "direct": "bench.nmpc.track_lemniscate / fly_clutter: simulated clock, true state, plant defaults",
              "sitl": "Betaflight 4.6 SITL (patched, ad-quad.cli) in ACRO, 1 kHz bridge, motor/ESC model, state from "
                      "mocap poses + MSP gyro, NMPC at 100 Hz on the wall clock; each run from a hover at its start",
              "tracking_error_definition": "distance from the true vehicle position to the nearest point of the path",
              "rc_to_motor_definition": "RC frame with a throttle step sent -> mean motor output half-way to the new "
                                        "level (bridge's motor log), armed on the floor"}
    lem_d, runs_d = _direct(params, args.seed, scenes)
    _say(f"direct: lemniscate error mean {lem_d['err'].mean() * 100:.2f} cm; starting the SITL")
    if not args.no_realtime:  # as `onboard --realtime` on the vehicle; the flight sim raises itself above it
        from drone_link.transport.session import enable_realtime

        config["sitl_control_scheduling"] = enable_realtime()
        _say(f"control loop scheduling: {config['sitl_control_scheduling']}")
    fl = SitlFlyer(params, args.seed)
    lem_s, runs_s, lat = None, [], []
    try:
        fl.arm()
        lat = fl.rc_to_motor_latency(args.latency_steps)
        _say(f"RC -> motor latency median {np.median(lat):.1f} ms over {len(lat)} steps")
        fl.take_off((0.0, 0.0))
        _say("airborne through Betaflight; lemniscate at 0.5 m/s")
        lem_s = _sitl_lemniscate(fl)
        _say(f"sitl lemniscate error mean {lem_s['err'].mean() * 100:.2f} cm, max {lem_s['err'].max() * 100:.1f} cm")
        for i, sc in enumerate(scenes):
            r = _sitl_clutter(fl, sc)
            runs_s.append(r)
            _say(f"sitl clutter {i + 1}/{len(scenes)} seed {sc['seed']}: {'goal' if r['goal'] else 'NO GOAL'}, "
                 f"penetrated {r['penetrated']}, min clearance {r['min_clearance']:.3f} m, {r['t']:.1f} s, "
                 f"late steps {fl.late}/{fl.steps}, load {os.getloadavg()[0]:.1f}")
            _write(args.json, _metrics(lem_d, runs_d, lem_s, runs_s, lat, _sitl_stats(fl)), config, runs_s, True)
        stats = _sitl_stats(fl)
    finally:
        fl.close()
    config["load_average_end"] = os.getloadavg()[0]
    m = _metrics(lem_d, runs_d, lem_s, runs_s, lat, stats)
    _write(args.json, m, config, runs_s, False)
    _print_table(m)
    _plot(args.png, lem_d, lem_s, scenes, runs_d, runs_s)
    print(f"wrote {args.json} and {args.png}")
    return 0


def _print_table(m: dict) -> None:
    f = lambda v, k=1.0, fmt="{:.2f}": "-" if v is None else fmt.format(v * k)  # noqa: E731
    rows = [
        ("lemniscate 0.5 m/s: error mean [cm]", f(m.get("sitl_tracking_error_mean_m_0p5"), 100),
         f(m["direct_tracking_error_mean_m_0p5"], 100), "sitl <= 5, <= 2x direct"),
        ("lemniscate 0.5 m/s: error max [cm]", f(m.get("sitl_tracking_error_max_m_0p5"), 100),
         f(m["direct_tracking_error_max_m_0p5"], 100), ""),
        (f"clutter goal rate ({m['clutter_scenes_sitl']} scenes)", f(m.get("sitl_clutter_goal_rate"), 100, "{:.0f} %"),
         f(m["direct_clutter_goal_rate"], 100, "{:.0f} %"), "100 %"),
        ("clutter runs with penetration", str(m.get("sitl_clutter_penetrations", "-")),
         str(m["direct_clutter_penetrations"]), "0"),
        ("clutter min clearance [m]", f(m.get("sitl_clutter_min_clearance_m"), 1, "{:.3f}"),
         f(m["direct_clutter_min_clearance_m"], 1, "{:.3f}"), ""),
    ]
    print(f"\n{'bench fc':<42}{'Betaflight SITL':>16}{'direct':>10}   target")
    for r in rows:
        print(f"{r[0]:<42}{r[1]:>16}{r[2]:>10}   {r[3]}")
    print(f"\nRC -> motor: median {f(m.get('rc_to_motor_ms_median'))} ms, p90 {f(m.get('rc_to_motor_ms_p90'))} ms; "
          f"SITL bridge {m['sitl_loop_hz']:.0f} Hz, motor replies per state packet {m['sitl_motor_reply_ratio']:.2f}, "
          f"Betaflight PID cycle {m['sitl_pid_cycle_us']} us; NMPC late steps {m['sitl_control_late_steps']}/"
          f"{m['sitl_control_steps']}, solve median {m['sitl_solve_ms_median']:.1f} ms, p99 {m['sitl_solve_ms_p99']:.1f} ms")


def _plot(png: Path, lem_d: dict, lem_s: dict | None, scenes: list, runs_d: list, runs_s: list) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig, axes = plt.subplots(1, 3, figsize=(16, 5))
    ax = axes[0]
    ax.plot(lem_d["path"][:, 0], lem_d["path"][:, 1], "k--", lw=1, label="reference")
    ax.plot(lem_d["xy"][:, 0], lem_d["xy"][:, 1], color="tab:blue", lw=1.2, label="direct motors")
    if lem_s is not None:
        ax.plot(lem_s["xy"][:, 0], lem_s["xy"][:, 1], color="tab:red", lw=1.2, label="through Betaflight SITL")
    ax.set_aspect("equal"); ax.set_title("lemniscate 0.5 m/s"); ax.legend(fontsize=8)
    ax = axes[1]
    e = lem_d["err"]
    ax.plot(np.arange(len(e)) * PERIOD, e * 100, color="tab:blue", label=f"direct (mean {e.mean() * 100:.2f} cm)")
    if lem_s is not None:
        ax.plot(lem_s["t"], lem_s["err"] * 100, color="tab:red",
                label=f"Betaflight SITL (mean {lem_s['err'].mean() * 100:.2f} cm)")
    ax.set_xlabel("t [s]"); ax.set_ylabel("distance to path [cm]"); ax.set_title("tracking error"); ax.legend(fontsize=8)
    ax = axes[2]
    if runs_s:
        i = int(np.argmin([r["min_clearance"] for r in runs_s]))
        sc = scenes[i]
        for cx, cy, r, _h in sc["cylinders"]:
            ax.add_patch(Circle((cx, cy), r, color="0.4"))
        ax.plot(sc["waypoints"][:, 0], sc["waypoints"][:, 1], "k--", lw=1, label="reference")
        ax.plot(runs_d[i]["xy"][:, 0], runs_d[i]["xy"][:, 1], color="tab:blue", lw=1.2, label="direct")
        ax.plot(runs_s[i]["xy"][:, 0], runs_s[i]["xy"][:, 1], color="tab:red", lw=1.2, label="Betaflight SITL")
        ax.set_title(f"clutter seed {sc['seed']} (closest SITL pass {runs_s[i]['min_clearance']:.2f} m)")
    ax.set_xlim(-2, 2); ax.set_ylim(-2, 2); ax.set_aspect("equal"); ax.legend(fontsize=8)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
