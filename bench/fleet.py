"""``agentic-diffusion bench fleet [--trials N] [--drones 1,2,3] [--workers W] [--parts scenarios,faults,load,router]``

Several drones in one arena, one instruction, on the simulated clock; what a fleet adds, measured.

- **scenarios**: seeded generated arenas (``sim.generators.generate_arena`` with every fleet size's start pads kept
  clear, so N = 1, 2, 3 fly the very same scene), each with an instruction naming up to three of the paper's
  scenario-1 objects, those the top camera shows and a flight can reach (``reachable_objects``). The whole server
  path below the REST layer: offline agent -> in-memory MCP client -> the fleet's MCP server -> each drone's tools
  -> the sky (ground reservations) -> zenoh -> each onboard node (NMPC keeping clear of the others) -> the simulated
  vehicles, on one fleet clock. With several drones the agent shares the targets out
  (``server.agents.fleet_split``); every drone flies back to its pad and lands when its share is done (the fleet
  servers' rule), N = 1 included, so the mission sets compare. Judged from the link's states of every drone (not
  from what the agent says): every target's leg reached by its drone at the right object, no contact with an
  obstacle (the plant's contact flag), every drone landed at the end. Separation: the smallest centre distance of
  two airborne drones at one simulated time, over every state of the trial.
- **throughput**: a queue of missions in one arena (each trial's targets, one mission each, ``--queue-repeat`` times
  over: a lab's queue, long enough that the drones are not mostly waiting for the last one), flown
  as a server flies its queue: each mission to the next free drone. Missions per simulated hour, N drones
  against one drone on the same queue. (A split mission is not a throughput measure: in the paper's 3 x 3 m
  arena its legs are short beside the take-offs and landings each share adds; ``fleet_sim_s_mean_nN`` shows it.)
- **faults** (real processes: each onboard node ``agentic-diffusion onboard --sim`` behind the ground's loopback
  zenoh router): SIGKILL one node mid-mission; the other drone's share must finish, its states keeping the
  separation from where the killed drone was last seen (it stays an obstacle in the sky and onboard).
- **load**: ``--load-missions`` REST missions (default 300), one drone after the other of 3, back to back through a
  real uvicorn and SQLite; the drones are real simulated ones (``serve --drones 3``), the instruction names an
  object the arena does not hold, so each mission runs the agent, the detector and the store but flies nothing: what
  is measured is the server, not flight time. Every mission must end stored with its outcome; resident memory growth
  after the first 50 missions; REST latency of the submissions and reads.
- **router**: ``bench.router``'s comparison (3 drones streaming at 100 Hz through a router vs peer to peer).

Writes ``bench/results/fleet.json`` (``{"metrics": {...}}``, the per-trial rows) and ``fleet.png``; prints a
table. ``--resume`` keeps the trials of an interrupted run (``bench/results/fleet_trials.jsonl``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import signal
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

RESULTS_DIR = Path(__file__).with_name("results")
OBJECTS = ["blue box", "black box", "fire extinguisher", "drawer"]
MIN_SEPARATION_M = 0.75
REACH_M = 0.25          # a leg's goal reached: the link's position within this, horizontally [m]
IN_VIEW_M = 1.15        # an object whose centre is this far from the arena middle, or nearer, is a target


# ---- one trial ------------------------------------------------------------------------------------------------
def trial_mission(seed: int) -> tuple[Any, list[str], str]:
    """(scene, targets, instruction) of trial ``seed``: the same for every fleet size."""
    from server.world import WorldSpec, load_scene

    scene, _, _ = load_scene(WorldSpec(seed=seed), drones=3)  # serve --drones 3's arena, for every fleet size
    # targets are objects the paper's top camera shows (it covers the 2 x 2 m middle; an object's body reaches
    # in from 1.15 m): one the generator put in a corner beyond is clutter, as a lab would not ask for what its
    # cameras cannot show
    # and that a flight can reach: the generator keeps 0.35 m between footprints, less than the inflated drone
    # needs, so now and then an object stands in a pocket sealed by furniture and the arena's edge; the planner
    # refuses such a target (rightly), and asking for it would measure the generator, not the fleet
    reach = reachable_objects(scene)
    seen = [o.category.replace("_", " ") for o in scene.objects
            if max(abs(o.x), abs(o.y)) <= IN_VIEW_M and o.id in reach]
    pool = [name for name in OBJECTS if name in seen]
    rng = np.random.default_rng([seed, 7])
    targets = [pool[i] for i in rng.choice(len(pool), min(3, len(pool)), replace=False)]
    named = targets[0] if len(targets) == 1 else ", the ".join(targets[:-1]) + " and the " + targets[-1]
    return scene, targets, "find the " + named


def reachable_objects(scene) -> set[str]:
    """Ids of the objects a flight from the fleet's first pad can reach at the tools' altitude: some free cell of
    the pad's connected free space (obstacles inflated as the planner inflates them, the scene as surveyed) lies
    within the inflation and standoff of the object's footprint, where the planner puts a goal beside it."""
    from scipy import ndimage

    from server.world import arena_pads
    from tools.context import ObstacleMap, ToolConfig
    from world.occupancy import footprint_distance

    cfg = ToolConfig()
    grid = ObstacleMap.from_scene(scene).grid(cfg.altitude_m, cfg.obstacle_inflation_m, cfg.grid_resolution_m)
    labels, _ = ndimage.label(~grid.occupied, structure=np.ones((3, 3)))
    r, c = grid.world_to_cell(np.asarray(arena_pads(1)[0][:2], float))
    if not (0 <= r < labels.shape[0] and 0 <= c < labels.shape[1]) or labels[r, c] == 0:
        return set()
    cells = grid.cell_to_world(np.argwhere(labels == labels[r, c]))
    near = cfg.obstacle_inflation_m + cfg.standoff_m + cfg.grid_resolution_m
    return {o.id for o in scene.objects if footprint_distance(o, cells).min() <= near}


class FleetWatch:
    """Every state of every drone as the link delivers it (repeats skipped): the trial's ground truth of where the
    drones were on the fleet's one clock."""

    def __init__(self, clients: dict[str, Any]) -> None:
        self.states: dict[str, list[tuple[float, float, float, float, bool]]] = {d: [] for d in clients}
        self._off = [c.subscribe_state(self._taker(d)) for d, c in clients.items()]

    def _taker(self, drone: str):
        rows = self.states[drone]

        def take(st) -> None:
            if not st.repeat:
                rows.append((float(st.t), *map(float, st.p), bool(st.airborne)))
        return take

    def stop(self) -> dict[str, np.ndarray]:
        for off in self._off:
            off()
        return {d: np.array(rows, float).reshape(-1, 5) for d, rows in self.states.items()}


def min_separation(tracks: dict[str, np.ndarray]) -> float:
    """The smallest centre distance of two airborne drones at one simulated time (inf with one drone)."""
    best = math.inf
    ids = list(tracks)
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            ta, tb = tracks[a], tracks[b]
            _, ia, ib = np.intersect1d(np.round(ta[:, 0], 6), np.round(tb[:, 0], 6), return_indices=True)
            both = (ta[ia, 4] > 0) & (tb[ib, 4] > 0)
            if both.any():
                best = min(best, float(np.linalg.norm(ta[ia][both, 1:4] - tb[ib][both, 1:4], axis=1).min()))
    return best


def judge(scene, targets: list[str], legs: list[dict], tracks: dict[str, np.ndarray]) -> dict[str, bool]:
    """target -> reached: a reached leg of it whose goal stands at an object of the target's kind, and the link's
    states of that leg's drone within ``REACH_M`` of the goal."""
    from bench.scenarios import object_at_goal

    out = {}
    for target in targets:
        ok = False
        for leg in legs:
            if leg.get("target") != target or leg.get("status") != "reached" or leg.get("goal_world") is None:
                continue
            goal = np.asarray(leg["goal_world"][:2], float)
            obj = object_at_goal(scene, goal)
            track = tracks.get(leg["drone"])
            if obj is None or obj.category.replace("_", " ") != target or track is None or not len(track):
                continue
            ok = ok or bool((np.hypot(*(track[:, 1:3] - goal).T) <= REACH_M).any())
        out[target] = ok
    return out


_CACHE: dict[str, Any] = {}  # per worker process: the detector and planners, loaded once


def _parts() -> tuple[Any, Any]:
    if not _CACHE:
        from planners import load_planner
        from tools.context import ToolConfig
        from tools.detection import make_detector

        planners: dict[str, Any] = {}
        _CACHE["detector"] = make_detector(ToolConfig())
        _CACHE["planners"] = lambda name: planners.setdefault(name, load_planner(name))
    return _CACHE["detector"], _CACHE["planners"]


async def _fly(contexts: dict[str, Any], instruction: str) -> Any:
    """The offline agent's mission on ``contexts``' drones through the fleet's MCP server, then every drone home."""
    from mcp import Client

    from server.agents.base import ToolSession
    from server.agents.offline import OfflineAgent
    from server.fleet import Fleet
    from server.mcp_server import build_mcp_server
    from server.missions import park_landed
    from server.tool_runtime import ToolRuntime
    from tools.registry import TOOLS

    fleet = Fleet([ToolRuntime(TOOLS, ctx, drone_id=d) for d, ctx in contexts.items()])
    try:
        async with Client(build_mcp_server(fleet)) as client:
            session = ToolSession(client, drones=fleet.ids if len(fleet) > 1 else None)
            outcome = await OfflineAgent().run(instruction, session)
        await asyncio.gather(*(park_landed(r) for r in fleet))
    finally:
        fleet.close()
    return outcome


def run_trial(seed: int, n: int) -> dict[str, Any]:
    """One generated mission flown by ``n`` drones; its record."""
    from server.world import arena_pads, fleet_ids
    from tools.simulated import simulated_fleet

    scene, targets, instruction = trial_mission(seed)
    detector, planners = _parts()
    t0 = time.perf_counter()
    fleet = simulated_fleet(scene, dict(zip(fleet_ids(n), arena_pads(n))), seed=seed, processes=False,
                            detector=detector, planner_loader=planners, min_separation_m=MIN_SEPARATION_M)
    watch = FleetWatch({d: h.client for d, h in fleet.sim.drones.items()})
    try:
        outcome = asyncio.run(_fly(fleet.contexts, instruction))
        time.sleep(0.2)  # the last states of the landing on their way
        tracks = watch.stop()
        collided = any(h.collided for h in fleet.sim.drones.values())
        landed = all(h.client.state() is not None and not h.client.state().airborne for h in fleet.sim.drones.values())
        sky = fleet.sky
        waits, blocked, max_wait = sky.waits, sky.blocked, sky.max_wait_s
    finally:
        next(iter(fleet.contexts.values())).close()
    lead = fleet_ids(n)[0]
    goals = {(leg.get("drone", lead), leg["target"]): leg["goal_world"] for leg in (outcome.plan or {}).get("legs", [])}
    legs = [dict(leg, drone=leg.get("drone", lead)) for leg in (outcome.result or {}).get("legs", [])]
    legs = [dict(leg, goal_world=goals.get((leg["drone"], leg["target"]))) for leg in legs]
    reached = judge(scene, targets, legs, tracks)
    sim_s = max((float(tr[-1, 0]) for tr in tracks.values() if len(tr)), default=0.0)
    sep = min_separation(tracks)
    return {"seed": seed, "drones": n, "instruction": instruction, "success": bool(all(reached.values()) and
            not collided and landed), "agent_success": outcome.success, "reached": reached, "collided": collided,
            "landed": landed, "min_separation_m": None if math.isinf(sep) else round(sep, 4), "sim_s": round(sim_s, 2),
            "wall_s": round(time.perf_counter() - t0, 2), "legs": len(legs),
            "diffusion_legs": sum(1 for leg in legs if not leg.get("fallback")),
            "shares": {d: [leg["target"] for leg in legs if leg["drone"] == d] for d in fleet_ids(n)},
            "sky_waits": waits, "sky_blocked": blocked, "sky_max_wait_s": round(max_wait, 3),
            "reply": outcome.reply[:1500]}


def _worker_trial(seed: int, n: int) -> dict[str, Any]:
    import logging

    logging.basicConfig(level=logging.ERROR, stream=sys.stderr)
    try:
        return run_trial(seed, n)
    except Exception as exc:  # noqa: BLE001 - a crashed trial is a failed trial, reported, never a lost run
        return {"seed": seed, "drones": n, "success": False, "error": f"{type(exc).__name__}: {exc}"}


def run_scenarios(trials: int, sizes: list[int], workers: int, checkpoint: Path, resume: bool) -> list[dict]:
    from tqdm import tqdm

    done = {}
    if resume and checkpoint.exists():
        for line in checkpoint.read_text().splitlines():
            row = json.loads(line)
            done[(row["seed"], row["drones"])] = row
    elif checkpoint.exists():
        checkpoint.unlink()
    todo = [(s, n) for n in sizes for s in range(trials) if (s, n) not in done]
    with ProcessPoolExecutor(workers) as pool, open(checkpoint, "a") as ck, \
            tqdm(total=len(todo), desc="fleet trials", file=sys.stderr) as bar:
        for row in pool.map(_worker_trial, *zip(*todo)) if todo else []:
            done[(row["seed"], row["drones"])] = row
            ck.write(json.dumps(row) + "\n")
            ck.flush()
            bar.update()
            bar.set_postfix_str(f"n={row['drones']} seed={row['seed']} {'ok' if row['success'] else 'FAIL'}")
    return [done[(s, n)] for n in sizes for s in range(trials)]


# ---- throughput -----------------------------------------------------------------------------------------------
async def _queue(contexts: dict[str, Any], missions: list[str]) -> list[Any]:
    """``missions`` flown as a server's queue does: each to the next free drone, one mission per drone at a time,
    every drone home and down after each (the fleet rule; one drone too, so the sets compare)."""
    from mcp import Client

    from server.agents.base import ToolSession
    from server.agents.offline import OfflineAgent
    from server.fleet import Fleet
    from server.mcp_server import build_mcp_server
    from server.tool_runtime import ToolRuntime
    from tools.registry import TOOLS

    fleet = Fleet([ToolRuntime(TOOLS, ctx, drone_id=d) for d, ctx in contexts.items()])
    todo: asyncio.Queue[str] = asyncio.Queue()
    for m in missions:
        todo.put_nowait(m)
    outcomes: list[Any] = []
    try:
        async with Client(build_mcp_server(fleet)) as client:
            async def drone_worker(d: str) -> None:
                session = ToolSession(client, drones=[d])
                while not todo.empty():
                    instruction = todo.get_nowait()
                    outcomes.append(await OfflineAgent().run(instruction, session))
                    await session.call("return_home", {})
            await asyncio.gather(*(drone_worker(d) for d in fleet.ids))
    finally:
        fleet.close()
    return outcomes


def run_throughput(seed: int, n: int, repeat: int = 4) -> dict[str, Any]:
    """The trial's targets as one mission each ("find the X"), ``repeat`` times over, queued on ``n`` drones in one
    arena."""
    from server.world import arena_pads, fleet_ids
    from tools.simulated import simulated_fleet

    scene, targets, _ = trial_mission(seed)
    missions = [f"find the {t}" for t in targets] * repeat
    detector, planners = _parts()
    fleet = simulated_fleet(scene, dict(zip(fleet_ids(n), arena_pads(n))), seed=seed, processes=False,
                            detector=detector, planner_loader=planners, min_separation_m=MIN_SEPARATION_M)
    watch = FleetWatch({d: h.client for d, h in fleet.sim.drones.items()})
    try:
        outcomes = asyncio.run(_queue(fleet.contexts, missions))
        time.sleep(0.2)
        tracks = watch.stop()
        collided = any(h.collided for h in fleet.sim.drones.values())
    finally:
        next(iter(fleet.contexts.values())).close()
    sim_s = max((float(tr[-1, 0]) for tr in tracks.values() if len(tr)), default=0.0)
    sep = min_separation(tracks)
    return {"seed": seed, "drones": n, "missions": len(missions), "succeeded": sum(o.success for o in outcomes),
            "sim_s": round(sim_s, 2), "collided": collided,
            "min_separation_m": None if math.isinf(sep) else round(sep, 4)}


def _worker_throughput(seed: int, n: int, repeat: int) -> dict[str, Any]:
    try:
        return run_throughput(seed, n, repeat)
    except Exception as exc:  # noqa: BLE001 - a crashed run is reported, never a lost benchmark
        return {"seed": seed, "drones": n, "error": f"{type(exc).__name__}: {exc}", "sim_s": None, "missions": 0}


def summarize_throughput(rows: list[dict], most: int) -> dict[str, Any]:
    """Missions per simulated hour of each fleet size over the same queues, and their ratio to one drone."""
    m: dict[str, Any] = {}
    for n in sorted({r["drones"] for r in rows}):
        mine = [r for r in rows if r["drones"] == n and r.get("sim_s")]
        hours = sum(r["sim_s"] for r in mine) / 3600
        m[f"queue_missions_per_sim_hour_n{n}"] = round(sum(r["missions"] for r in mine) / hours, 1) if hours else None
        m[f"queue_success_rate_n{n}"] = round(sum(r["succeeded"] for r in mine) /
                                              max(sum(r["missions"] for r in mine), 1), 4)
    one, many = m.get("queue_missions_per_sim_hour_n1"), m.get(f"queue_missions_per_sim_hour_n{most}")
    if one and many:
        m[f"fleet_throughput_ratio_{most}v1"] = round(many / one, 3)
    seps = [r["min_separation_m"] for r in rows if r.get("min_separation_m") is not None]
    m["queue_min_separation_m"] = round(min(seps), 4) if seps else None
    m["queue_collisions"] = sum(1 for r in rows if r.get("collided"))
    return m


# ---- faults -------------------------------------------------------------------------------------------------------
def run_kill_node(seed: int = 0) -> dict[str, Any]:
    """Two drones as processes behind the ground's router; drone1's node is SIGKILLed while it flies its share."""
    from server.world import arena_pads, fleet_ids
    from tools.simulated import simulated_fleet

    scene, _, instruction = trial_mission(seed)
    detector, planners = _parts()
    fleet = simulated_fleet(scene, dict(zip(fleet_ids(2), arena_pads(2))), seed=seed, processes=True,
                            detector=detector, planner_loader=planners, min_separation_m=MIN_SEPARATION_M)
    watch = FleetWatch({d: h.client for d, h in fleet.sim.drones.items()})
    victim = fleet.sim.drones["drone1"]
    killed_at: list[float] = []

    async def kill_when_flying() -> None:
        while not killed_at:
            snap = fleet.sky.snapshot().get("drone1", {})
            st = victim.client.state()
            if snap.get("kind") == "path" and st is not None and st.airborne:
                victim.process.send_signal(signal.SIGKILL)
                killed_at.append(float(st.t))
                return
            await asyncio.sleep(0.02)

    async def both() -> Any:
        killer = asyncio.create_task(kill_when_flying())
        try:
            return await _fly(fleet.contexts, instruction)
        finally:
            killer.cancel()

    try:
        outcome = asyncio.run(both())
        tracks = watch.stop()
    finally:
        next(iter(fleet.contexts.values())).close()
    legs = (outcome.result or {}).get("legs", [])
    survivor = [leg for leg in legs if leg.get("drone") == "drone0"]
    last = tracks["drone1"][-1] if len(tracks["drone1"]) else None
    after = tracks["drone0"][tracks["drone0"][:, 0] >= (killed_at[0] if killed_at else 0.0)]
    airborne = after[after[:, 4] > 0]
    clearance = (float(np.linalg.norm(airborne[:, 1:4] - last[1:4], axis=1).min())
                 if last is not None and last[4] > 0 and len(airborne) else None)
    return {"killed": bool(killed_at), "killed_at_s": killed_at[0] if killed_at else None,
            "survivor_legs": [(leg["target"], leg["status"]) for leg in survivor],
            "survivor_succeeded": bool(survivor) and all(leg["status"] == "reached" for leg in survivor),
            "survivor_clearance_to_last_seen_m": clearance, "reply": outcome.reply[:1500]}


def _start_router(port: int):
    import subprocess

    proc = subprocess.Popen([sys.executable, "-m", "server.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"],
                            cwd=Path(__file__).resolve().parents[1], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    assert proc.stdout is not None and "ready" in proc.stdout.readline()
    return proc


def run_kill_router(hover_s: float = 4.0) -> dict[str, Any]:
    """Two drones (processes, wall clock) and the ground, all clients of an ``agentic-diffusion router`` process;
    both hover, the router is SIGKILLed for ``hover_s``, then started again on its port. Each node must fall back
    on its own watchdog (hold, then land), both links must come back, and both drones fly again."""
    from drone_link.ground.client import DroneClient
    from drone_link.simulated.drones import spawn_onboard
    from drone_link.transport.session import free_tcp_port
    from world.scene import Scene

    port, ids = free_tcp_port(), ["drone0", "drone1"]
    starts = {"drone0": (-0.5, -0.5, 0.0), "drone1": (0.5, 0.5, 0.0)}
    router = _start_router(port)
    procs, clients = [], {}
    ep = f"tcp/127.0.0.1:{port}"
    try:
        for i, d in enumerate(ids):
            procs.append(spawn_onboard(Scene(), starts[d], drone_id=d, clock="wall", seed=i, listen=None,
                                       extra=["--router", ep, "--fleet", ids[1 - i]]))
            clients[d] = DroneClient(d, connect=[ep], mode="client")
        up = all(c.wait_connected(60) for c in clients.values())
        took_off = up and all(c.command("takeoff").accepted for c in clients.values())
        hovering = took_off and all(c.wait_for(lambda st: st.p[2] > 0.8 and st.mode.label == "hover", 20)
                                    for c in clients.values())
        router.send_signal(signal.SIGKILL)
        router.wait(5)
        events: dict[str, list] = {d: [] for d in ids}
        offs = [c.subscribe_events(lambda ev, d=d: events[d].append(ev)) for d, c in clients.items()]
        time.sleep(hover_s)
        router = _start_router(port)
        back = all(c.wait_for(lambda st: time.monotonic() - st.received < 0.5, 30) is not None
                   for c in clients.values())
        modes = {d: c.state().mode.label for d, c in clients.items()}
        for off in offs:
            off()
        # the fleet flies on: take off again where a watchdog landed, then one short leg each
        resumed = {}
        for d, c in clients.items():
            if c.state().mode.label in ("land", "descend"):  # the watchdog's landing: let it finish first
                c.wait_for(lambda st: st.mode.label == "landed", 30)
            if c.state().mode.label == "landed":
                c.command("takeoff")
                c.wait_for(lambda st: st.p[2] > 0.8 and st.mode.label == "hover", 20)
            elif c.state().mode.label == "hold":
                c.command("resume")
            p = c.state().p
            res = c.fly_path(np.array([p, [p[0], p[1] + 0.4, 1.0]]), timeout_s=20)
            resumed[d] = str(res.status)
    finally:
        for c in clients.values():
            c.close()
        for p in procs:
            p.terminate()
            p.wait(10)
        router.terminate()
        router.wait(10)
    return {"hovering_before": bool(hovering), "links_back": bool(back), "modes_after_outage": modes,
            "watchdog_events": {d: sorted({f"{e.kind}: {e.text}"[:90] for e in evs}) for d, evs in events.items()},
            "resumed_legs": resumed,
            "held_or_landed": all(m in ("hold", "land", "landed", "descend") for m in modes.values()),
            "fleet_resumed": all(v == "reached" for v in resumed.values())}


# ---- load ---------------------------------------------------------------------------------------------------------
LOAD_INSTRUCTION = "find the unicorn"  # no such object in the arena: the agent observes, grounds, finds nothing


def run_load(missions: int, drones: int = 3, seed: int = 0) -> dict[str, Any]:
    """``missions`` REST missions submitted back to back to a real uvicorn serving ``drones`` simulated drones
    (each node its own process), every one waited for; the server's memory and its REST latency."""
    import tempfile
    import threading

    import httpx
    import uvicorn

    from drone_link.transport.session import free_tcp_port
    from server.app import create_app
    from server.settings import Settings

    tmp = Path(tempfile.mkdtemp(prefix="ad_fleet_load_"))
    port = free_tcp_port()
    settings = Settings(port=port, data_dir=tmp, drones=drones, seed=seed, workers=2)
    server = uvicorn.Server(uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.1)
    post_ms, get_ms, ids, rss = [], [], [], {}
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60) as c:
            ids_ = [d["id"] for d in c.get("/drones").json()]
            for i in range(missions):
                t = time.perf_counter()
                r = c.post("/missions", json={"instruction": LOAD_INSTRUCTION, "agent": "offline",
                                              "drone": ids_[i % len(ids_)]})  # spread over the drones
                post_ms.append(1e3 * (time.perf_counter() - t))
                r.raise_for_status()
                ids.append(r.json()["id"])
            finished: set[str] = set()
            from tqdm import tqdm

            with tqdm(total=missions, desc="load missions", file=sys.stderr) as bar:
                while len(finished) < missions:
                    for mid in ids:
                        if mid in finished:
                            continue
                        t = time.perf_counter()
                        status = c.get(f"/missions/{mid}").json()["status"]
                        get_ms.append(1e3 * (time.perf_counter() - t))
                        if status not in ("queued", "running"):
                            finished.add(mid)
                            bar.update()
                            if len(finished) in (50, missions):
                                rss[len(finished)] = _rss_mb()
                        else:
                            break  # missions end in submission order per drone: look again later
                    time.sleep(0.1)
            final = [c.get(f"/missions/{mid}").json() for mid in ids]
            per_drone = {d["id"]: d["queue"] for d in c.get("/drones").json()}
    finally:
        server.should_exit = True
        thread.join(30)
    stored = sum(1 for m in final if m["status"] in ("succeeded", "failed") and (m.get("reply") or m.get("error")))
    by_drone: dict[str, int] = {}
    for m in final:
        for d in m["drones"]:
            by_drone[d] = by_drone.get(d, 0) + 1
    return {"missions": missions, "stored_with_outcome": stored, "missions_by_drone": by_drone,
            "queues_left": per_drone, "rss_mb_after_50": round(rss.get(50, 0.0), 1),
            "rss_mb_end": round(rss.get(missions, 0.0), 1),
            "rss_growth_after_50": round(rss[missions] / rss[50] - 1.0, 4) if 50 in rss and missions in rss else None,
            "post_ms_p50": round(float(np.percentile(post_ms, 50)), 2),
            "post_ms_p99": round(float(np.percentile(post_ms, 99)), 2),
            "get_ms_p99": round(float(np.percentile(get_ms, 99)), 2) if get_ms else None}


def _rss_mb() -> float:
    """This process's resident memory [MiB] (Linux /proc; the server runs in it)."""
    pages = int(Path("/proc/self/statm").read_text().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


# ---- report -------------------------------------------------------------------------------------------------------
def summarize(rows: list[dict], sizes: list[int]) -> dict[str, Any]:
    m: dict[str, Any] = {}
    for n in sizes:
        mine = [r for r in rows if r["drones"] == n]
        m[f"fleet_success_rate_n{n}"] = round(sum(r["success"] for r in mine) / max(len(mine), 1), 4)
        m[f"fleet_trials_n{n}"] = len(mine)
        sims = [r["sim_s"] for r in mine if r.get("sim_s")]
        m[f"fleet_sim_s_mean_n{n}"] = round(statistics.mean(sims), 2) if sims else None
        m[f"fleet_missions_per_sim_hour_n{n}"] = round(3600 * len(sims) / sum(sims), 2) if sims else None
    seps = [r["min_separation_m"] for r in rows if r.get("min_separation_m") is not None]
    m["fleet_min_separation_m"] = round(min(seps), 4) if seps else None
    m["fleet_separation_violations"] = sum(1 for s in seps if s < MIN_SEPARATION_M)
    m["fleet_collisions"] = sum(1 for r in rows if r.get("collided"))
    legs = sum(r.get("legs", 0) for r in rows)
    m["fleet_diffusion_leg_rate"] = round(sum(r.get("diffusion_legs", 0) for r in rows) / legs, 4) if legs else None
    m["fleet_sky_waits"] = sum(r.get("sky_waits", 0) for r in rows)
    m["fleet_sky_blocked"] = sum(r.get("sky_blocked", 0) for r in rows)
    return m


def _table(out: dict[str, Any]) -> str:
    m = out["metrics"]
    sizes = out["sizes"]
    lines = ["| drones | trials | success | sim s / mission | missions / sim h |", "|---|---|---|---|---|"]
    for n in sizes:
        lines.append(f"| {n} | {m[f'fleet_trials_n{n}']} | {100 * m[f'fleet_success_rate_n{n}']:.1f} % | "
                     f"{m[f'fleet_sim_s_mean_n{n}']} | {m[f'fleet_missions_per_sim_hour_n{n}']} |")
    lines += ["", "| metric | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in m.items() if not k.startswith(("fleet_trials", "fleet_sim_s_mean",
                                                                             "fleet_missions_per", "fleet_success"))]
    return "\n".join(lines)


def _plot(rows: list[dict], sizes: list[int], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    sims = [[r["sim_s"] for r in rows if r["drones"] == n and r.get("sim_s")] for n in sizes]
    a.boxplot(sims, tick_labels=[str(n) for n in sizes])
    a.set_xlabel("drones")
    a.set_ylabel("simulated seconds per mission")
    a.set_title("mission time (same missions)")
    seps = [r["min_separation_m"] for r in rows if r.get("min_separation_m") is not None]
    b.hist(seps, bins=20, color="tab:blue")
    b.axvline(MIN_SEPARATION_M, color="tab:red", label=f"minimum {MIN_SEPARATION_M} m")
    b.set_xlabel("closest approach of two airborne drones per trial [m]")
    b.set_ylabel("trials")
    b.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=30, help="seeded generated missions per fleet size")
    parser.add_argument("--drones", default="1,2,3", help="fleet sizes, comma-separated")
    parser.add_argument("--workers", type=int, default=2, help="trial processes at once (one per core)")
    parser.add_argument("--parts", default="scenarios,throughput,faults,load,router",
                        help="which parts to run: scenarios, throughput, faults, load, router")
    parser.add_argument("--throughput-seeds", type=int, default=10, help="arenas whose mission queues are flown")
    parser.add_argument("--queue-repeat", type=int, default=4,
                        help="each arena's queue: every trial target as a mission, this many times over")
    parser.add_argument("--load-missions", type=int, default=300)
    parser.add_argument("--resume", action="store_true", help="keep the trials of an interrupted run")
    parser.add_argument("--json", type=Path, default=RESULTS_DIR / "fleet.json")


def run(args: argparse.Namespace) -> int:
    sizes = [int(v) for v in str(args.drones).split(",") if v.strip()]
    parts = {p.strip() for p in args.parts.split(",")}
    out: dict[str, Any] = {"sizes": sizes, "trials": args.trials, "machine": f"{os.cpu_count()} cores",
                           "date": time.strftime("%Y-%m-%d"), "metrics": {}}
    if args.json.exists():  # parts not run this time keep their last figures
        old = json.loads(args.json.read_text())
        out["metrics"].update(old.get("metrics", {}))
        out.update({k: v for k, v in old.items() if k in ("rows", "throughput", "faults", "load", "router")})
    t0 = time.perf_counter()
    if "scenarios" in parts:
        rows = run_scenarios(args.trials, sizes, args.workers, RESULTS_DIR / "fleet_trials.jsonl", args.resume)
        out["rows"] = rows
        out["metrics"].update(summarize(rows, sizes))
        _plot(rows, sizes, args.json.with_suffix(".png"))
    if "throughput" in parts:
        from concurrent.futures import ProcessPoolExecutor as Pool

        jobs = [(seed, n, args.queue_repeat) for seed in range(args.throughput_seeds) for n in (1, max(sizes))]
        with Pool(args.workers) as pool:
            from tqdm import tqdm

            out["throughput"] = list(tqdm(pool.map(_worker_throughput, *zip(*jobs)), total=len(jobs),
                                          desc="mission queues", file=sys.stderr))
        out["metrics"].update(summarize_throughput(out["throughput"], max(sizes)))
    if "faults" in parts:
        out["faults"] = {"kill_node": run_kill_node(), "kill_router": run_kill_router()}
        r = out["faults"]["kill_router"]
        out["metrics"]["fault_kill_router_held_or_landed"] = r["held_or_landed"]
        out["metrics"]["fault_kill_router_fleet_resumed"] = r["fleet_resumed"]
        k = out["faults"]["kill_node"]
        out["metrics"]["fault_kill_node_survivor_succeeded"] = k["survivor_succeeded"]
        out["metrics"]["fault_kill_node_clearance_m"] = k["survivor_clearance_to_last_seen_m"]
    if "load" in parts:
        out["load"] = run_load(args.load_missions)
        ld = out["load"]
        out["metrics"].update({"load_missions": ld["missions"], "load_stored_with_outcome": ld["stored_with_outcome"],
                               "load_rss_growth_after_50": ld["rss_growth_after_50"],
                               "load_rest_post_ms_p99": ld["post_ms_p99"], "load_rest_get_ms_p99": ld["get_ms_p99"]})
    if "router" in parts:
        from bench.router import compare

        pair = compare(None, argparse.Namespace(duration=10.0, chunk=1.0, rate=100.0))
        out["router"] = pair
        out["metrics"].update({"router_rtt_ms_p99": pair["router"]["rtt_ms_p99"],
                               "peer_rtt_ms_p99": pair["peer"]["rtt_ms_p99"],
                               "router_delivery_rate_min": pair["router"]["delivery_rate_min"]})
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2, default=str))
    if "rows" in out:
        print(_table(out))
    print(json.dumps({k: v for k, v in out["metrics"].items()}, indent=1))
    print(f"wrote {args.json}")
    return 0
