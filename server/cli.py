"""The one console script, ``agentic-diffusion``.

Each subcommand lives in its own module, imported only when that subcommand runs, so ``--help`` and light
commands never pay for torch or CasADi start-up. A module serving a subcommand defines
``add_arguments(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# (words, module, one-line help). Words are matched longest first: "bench nmpc" before "bench".
COMMANDS: list[tuple[tuple[str, ...], str, str]] = [
    (("demo",), "server.demo", "run one whole mission in the simulator and write a report"),
    (("replay",), "server.replay", "re-run the ground side of a flight record and compare its plan"),
    (("serve",), "server.app", "REST + MCP (streamable HTTP at /mcp) + dashboard"),
    (("mcp",), "server.mcp_stdio", "MCP over stdio, for desktop clients"),
    (("onboard",), "server.onboard_cli", "the onboard node: NMPC loop, watchdog, vehicle adapter"),
    (("mocap", "bridge"), "sensors.mocap_bridge", "forward motion capture (NatNet / zenoh) to the onboard node"),
    (("router",), "server.router_cli", "a fleet's zenoh router: ground and drones as clients, TLS, ACL per drone"),
    (("keys", "init"), "server.keys_cli", "create the drone link's CA and ground/onboard/router certificates"),
    (("calibrate",), "sensors.calibration_cli", "calibrate a camera: intrinsics (board images) or top-view (floor "
                                                "markers)"),
    (("scene", "show"), "sim.show", "render both camera views and the occupancy of a generated scene"),
    (("dataset", "build"), "training.planner_dataset", "build a planner dataset (A* labels on generated scenes)"),
    (("train",), "training.pipeline", "train a model from a config (--config F), or a planner by epochs"),
    (("bench", "planner"), "bench.planner", "diffusion planners vs A*: success, length, latency"),
    (("bench", "movingai"), "bench.movingai", "write generated MovingAI .map files of the map styles"),
    (("bench", "nmpc"), "bench.nmpc", "NMPC: solve time (RTI vs IPOPT), tracking, clutter suite"),
    (("bench", "fc"), "bench.fc", "NMPC through Betaflight SITL vs direct motors: tracking, clutter, RC latency"),
    (("bench", "link"), "bench.link", "zenoh link: round trip, delivery, loss detection"),
    (("bench", "fleet"), "bench.fleet", "several drones, one instruction: success, separation, throughput, faults, "
                                         "load"),
    (("bench", "router"), "bench.router", "zenoh link through a fleet's router vs peer to peer, 3 drones at 100 Hz"),
    (("bench", "detector"), "bench.detector", "offline detector: grounding accuracy and latency"),
    (("bench", "scenarios"), "bench.scenarios", "the paper's four scenarios end to end"),
    (("bench", "wording"), "bench.wording", "the offline agent's reading of generated requests (no flying)"),
    (("bench", "astar"), "bench.astar", "A* query time on 128 x 128 grids vs scipy Dijkstra"),
    (("bench", "render"), "bench.render", "renderer throughput for training-image generation"),
    (("bench", "compare"), "bench.compare", "two runs of one benchmark (before / after a change), metric by metric"),
    (("bench", "fuzz"), "bench.fuzz", "hostile input at every boundary: REST, MCP tools, link decoders"),
]

LIVE_COMMANDS = (("serve",), ("demo",))  # the subcommands that take --foxglove [PORT] (server/foxglove_live.py)


def _usage() -> str:
    lines = ["usage: agentic-diffusion COMMAND [options]   (COMMAND --help for its options)", "", "commands:"]
    for words, _, text in COMMANDS:
        lines.append(f"  {' '.join(words):<18} {text}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    for words, module_name, text in sorted(COMMANDS, key=lambda c: -len(c[0])):
        if tuple(argv[: len(words)]) == words:
            module = importlib.import_module(module_name)
            parser = argparse.ArgumentParser(prog="agentic-diffusion " + " ".join(words), description=text)
            module.add_arguments(parser)
            live = importlib.import_module("server.foxglove_live") if words in LIVE_COMMANDS else None
            if live is not None:  # serve and demo stream their flights to Foxglove on --foxglove
                live.add_arguments(parser)
            args = parser.parse_args(argv[len(words):])
            if live is not None:
                return int(live.run_with(args, module.run) or 0)
            return int(module.run(args) or 0)
    if argv and argv[0] not in ("-h", "--help"):
        print(f"unknown command: {' '.join(argv[:2])!r}\n", file=sys.stderr)
        print(_usage(), file=sys.stderr)
        return 2
    print(_usage())
    return 0


if __name__ == "__main__":
    sys.exit(main())
