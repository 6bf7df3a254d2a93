"""``agentic-diffusion demo [INSTRUCTION ...] [--scenario NAME] [--seed N] [--out DIR] [--agent NAME]``

One whole mission through the stack, in the simulator: agent -> MCP tools (in-memory MCP client) -> view
selection, grounding, mission planning -> diffusion planners -> zenoh drone link -> onboard NMPC -> simulated
vehicle. With no instruction the scenario's own requests run in one conversation (scenario 1: "find the blue
box, fire extinguisher, and the black box", then "find the drawer"). Writes a report under ``--out``: markdown,
PNGs of both views with detections, planned and flown paths, JSONL events; prints the outcome. Exit status:
0 every request succeeded, 3 the demo ran but a request did not succeed (the report says why), 2 bad input.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import sys
import time
from pathlib import Path
from typing import Any

DEFAULT_SCENARIO = "scenario1"
EXIT_REQUEST_FAILED = 3  # distinct from 1, which an unexpected crash gives
FALLBACK_INSTRUCTIONS = ["find the blue box, fire extinguisher, and the black box.", "find the drawer"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("instruction", nargs="*", help="instruction(s), run in one conversation (default: the "
                                                       "scenario's requests)")
    parser.add_argument("--scenario", default=None, help=f"scenario name or YAML file (default {DEFAULT_SCENARIO}; "
                                                         "'arena' = a generated arena with scenario 1's objects)")
    parser.add_argument("--seed", type=int, default=0, help="trial / scene seed")
    parser.add_argument("--site", type=Path, default=None, help="site file (docs/site.md): fly a real site's drone "
                                                                "instead (give the instruction; kind: sim = the "
                                                                "simulated arena it names)")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="report directory (out/ is git-ignored)")
    parser.add_argument("--agent", choices=["auto", "claude", "offline"], default="auto",
                        help="'auto' = Claude when ANTHROPIC_API_KEY is set, else the offline agent")
    parser.add_argument("--drones", type=int, default=1, help="simulated drones in the arena (default 1): drone0 "
                                                              "... droneN-1, each onboard node its own process; "
                                                              "the targets are split among them")
    parser.add_argument("--vehicle", choices=["sim", "betaflight-sitl"], default="sim",
                        help="sim: NMPC thrusts into the plant, simulated clock (default, fast); betaflight-sitl: "
                             "through Betaflight 4.6 SITL, real time (docs/fc.md)")


def _scenario_requests(name: str | None) -> list[str]:
    if name is None:
        return FALLBACK_INSTRUCTIONS
    try:
        from sim.scenario import load_scenario

        return [r.instruction for r in load_scenario(name).requests]
    except Exception:
        return FALLBACK_INSTRUCTIONS


class _ProgressBar:
    """tqdm bar on stderr for execute_mission's progress notifications."""

    def __init__(self) -> None:
        self.bar = None

    def __call__(self, kind: str, data: dict[str, Any]) -> None:
        from tqdm import tqdm

        if kind == "tool_call":
            print(f"  -> {data['name']}({json.dumps(data['arguments'])[:100]})", file=sys.stderr)
            if data["name"] == "execute_mission":
                self.bar = tqdm(total=100, desc="flying", unit="%", file=sys.stderr, leave=False)
        elif kind == "progress" and self.bar is not None:
            total = data.get("total") or 1.0
            self.bar.n = min(100, round(100 * data["progress"] / total))
            self.bar.set_postfix_str((data.get("message") or "")[:40])
            self.bar.refresh()
        elif kind == "tool_result":
            if data["name"] == "execute_mission" and self.bar is not None:
                self.bar.close()
                self.bar = None
            if data["is_error"]:
                print(f"     error: {str(data['error'])[:200]}", file=sys.stderr)


async def run_demo(instructions: list[str], *, scenario: str | None, seed: int, out: Path, agent_name: str,
                   context: Any = None, tools: Any = None, agent_factory: Any = None,
                   site: Path | None = None, vehicle: str = "sim", drones: int = 1) -> list[dict[str, Any]]:
    """Run ``instructions`` in one conversation; returns one summary dict per instruction. ``drones`` > 1 flies
    a simulated fleet (``server.world.build_contexts``), every request split among its drones."""
    from server.capabilities import close_context
    from server.fleet import Fleet
    from server.flight_record import RECORD_NAME, recorder_for
    from server.mcp_server import build_mcp_server
    from server.missions import default_agent_factory
    from server.settings import get_settings
    from server.tool_runtime import ToolRuntime
    from server.world import build_context, build_contexts, drone_ids, world_spec

    settings = get_settings()
    agent_name = settings.resolve_agent(agent_name)
    own_context = context is None
    kw = dict(detector_backend=settings.detector_backend, detector_model_dir=settings.detector_model_dir,
              allow_downloads=settings.allow_downloads)
    if own_context:
        spec = world_spec(site=site, scenario=scenario, seed=seed)
        ids = drone_ids(spec, drones, settings.drone_id)
        contexts = (await asyncio.to_thread(build_contexts, spec, ids, **kw)) if len(ids) > 1 else \
            {ids[0]: await asyncio.to_thread(build_context, spec, vehicle=vehicle, **kw)}
    else:
        contexts = {settings.drone_id: context}
    if tools is None:
        from tools.registry import TOOLS as tools
    fleet = Fleet([ToolRuntime(tools, ctx, workers=settings.workers, drone_id=d,
                               allow_real_vehicle=settings.fly_real_vehicle) for d, ctx in contexts.items()])
    server = build_mcp_server(fleet, max_image_bytes=settings.max_image_bytes)
    agent = (agent_factory or default_agent_factory(settings))(agent_name)
    out.mkdir(parents=True, exist_ok=True)
    summaries: list[dict[str, Any]] = []
    every = list(contexts.values())
    recorder = recorder_for(every if len(every) > 1 else every[0], out / RECORD_NAME, instructions=instructions,
                            agent=agent_name, scenario=scenario, seed=seed)
    try:
        with contextlib.ExitStack() as recording:
            recording.callback(recorder.close)  # last out: a failed run leaves a readable record too
            for runtime in fleet:
                recording.enter_context(runtime.recording(recorder, close=False))
            await _run_conversation(instructions, agent, agent_name, server, fleet, out, summaries, recorder)
    finally:
        fleet.close()
        if own_context:
            for ctx in contexts.values():
                await asyncio.to_thread(close_context, ctx)
    _write_index(out, summaries, scenario, seed, agent_name)
    return summaries


async def _run_conversation(instructions: list[str], agent: Any, agent_name: str, server: Any, fleet: Any,
                            out: Path, summaries: list[dict[str, Any]], recorder: Any) -> None:
    """The requests one after the other in one conversation; a summary per request into ``summaries``."""
    from mcp import Client

    from server.agents.base import ToolSession
    from server.missions import park_landed
    from server.report import DroneTrack, write_artifacts

    history: list[Any] = []
    async with Client(server) as client:
        for i, instruction in enumerate(instructions, 1):
            print(f"[{i}/{len(instructions)}] {agent_name} agent: {instruction!r}", file=sys.stderr)
            events: list[dict[str, Any]] = []
            bar = _ProgressBar()

            def sink(kind: str, data: dict[str, Any], events=events, bar=bar) -> None:
                events.append({"t": time.time(), "kind": kind, "data": data})
                bar(kind, data)
                if kind != "progress":  # the agent's tool calls; the runtime records each result in full
                    recorder.event(kind, data)

            t0 = time.perf_counter()
            tracks = {r.drone_id: DroneTrack(r.context).start() for r in fleet}
            session = ToolSession(client, sink, drones=fleet.ids if len(fleet) > 1 else None)
            try:
                outcome = await agent.run(instruction, session, history=history)
                if len(fleet) > 1:  # as a server's fleet missions end: landed, out of the others' way
                    await asyncio.gather(*(park_landed(r) for r in fleet))
            finally:
                points = {d: await t.stop() for d, t in tracks.items()}
            wall = time.perf_counter() - t0
            history = outcome.history
            recorder.event("request_finished", {"index": i, "instruction": instruction, "success": outcome.success,
                                                "reply": outcome.reply})
            lead = fleet.lead.drone_id
            data = dict(outcome.model_dump(), track=points[lead], tracks=points if len(points) > 1 else None)
            names = await asyncio.to_thread(write_artifacts, data, fleet.lead.context, out / f"request_{i}", events)
            summaries.append({"instruction": instruction, "success": outcome.success, "reply": outcome.reply,
                              "wall_s": round(wall, 2), "dir": f"request_{i}", "artifacts": names,
                              "legs": [(leg["target"], leg["view"], leg["status"], leg.get("drone", lead))
                                       for leg in (outcome.result or {}).get("legs", [])],
                              "usage": outcome.usage.model_dump()})


def _write_index(out: Path, summaries: list[dict[str, Any]], scenario: str | None, seed: int, agent: str) -> None:
    lines = ["# AgenticDiffusion demo", "", f"- scenario: `{scenario or 'generated arena'}`, seed {seed}",
             f"- agent: `{agent}`", "", "| # | instruction | outcome | legs | wall time [s] |", "|---|---|---|---|---|"]
    for i, s in enumerate(summaries, 1):
        legs = ", ".join(f"{t} ({v}, {d}): {st}" for t, v, st, d in s["legs"]) or "-"
        lines.append(f"| {i} | [{s['instruction']}]({s['dir']}/report.md) | "
                     f"{'success' if s['success'] else 'failed'} | {legs} | {s['wall_s']} |")
    lines.append("")
    for i, s in enumerate(summaries, 1):
        lines += [f"## {i}. {s['instruction']}", "", s["reply"], ""]
        lines += [f"![{n}]({s['dir']}/{n})" for n in s["artifacts"] if n.endswith(".png")]
        lines.append("")
    (out / "report.md").write_text("\n".join(lines), encoding="utf-8")
    (out / "summary.json").write_text(json.dumps(summaries, indent=2), encoding="utf-8")


def run(args: argparse.Namespace) -> int:
    import logging

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    scenario = args.scenario or DEFAULT_SCENARIO
    if scenario == "arena":
        scenario = None
    seed, site = args.seed, None
    if args.site is not None:
        from server.world import world_spec
        from world.site import SiteError

        try:
            spec = world_spec(site=args.site)
        except SiteError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        scenario, seed, site = (spec.scenario, spec.seed, None) if spec.site is None else (None, 0, spec.site)
        if site is not None and not args.instruction:
            print("error: with a kind: lab site give the instruction to fly (a real site has no scenario "
                  "requests)", file=sys.stderr)
            return 2
    instructions = args.instruction and [" ".join(args.instruction)] or _scenario_requests(scenario)
    try:
        summaries = asyncio.run(run_demo(instructions, scenario=scenario, seed=seed, out=args.out,
                                         agent_name=args.agent, site=site, vehicle=args.vehicle,
                                         drones=args.drones))
    except Exception as exc:  # a clear message instead of a traceback for a user's mistake
        from sensors.base import SensorError
        from server.world import UnknownScenario

        if isinstance(exc, (UnknownScenario, ValueError, SensorError)):
            print(f"error: {exc}", file=sys.stderr)
            return 2
        raise
    for i, s in enumerate(summaries, 1):
        print(f"{i}. {s['instruction']!r}: {'SUCCESS' if s['success'] else 'FAILED'} ({s['wall_s']} s)")
        for target, view, status, drone in s["legs"]:
            print(f"     {target:<20} {view:<4} {drone:<8} {status}")
        print(f"     {s['reply']}")
    print(f"report: {args.out / 'report.md'}")
    return 0 if summaries and all(s["success"] for s in summaries) else EXIT_REQUEST_FAILED
