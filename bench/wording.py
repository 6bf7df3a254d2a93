"""``agentic-diffusion bench wording [--random N] [--seed S]``: the offline agent's reading of generated requests.

No flying: each of the N requests of ``bench scenarios --random N --seed S`` (``sim.random_scenarios``) is parsed
by the offline agent's parser (``server.agents.parsing.parse_instruction``) and compared with what the generator
meant (``RandomScenario.intended``):

- ``parse``: the task (navigate / landing site / nearest to), the target phrases in visiting order, the order
  flag (not for "..., then land", where "then" orders only the landing), the landing after the targets and the
  "nearest to" reference all as intended;
- ``understood``: the parse is right and the detector's text side (``Detector.understand``, what ``ground``
  will look for) maps every target phrase, and the reference, to the intended catalogue kind.

Per wording kind and overall; JSON (flat ``metrics``: ``wording_parse_rate``, ``wording_understood_rate``,
``wording_parse_rate_<kind>``, ``wording_understood_rate_<kind>``) to ``bench/results/wording.json``, with every
miss listed. Seconds for hundreds of requests (the detector's text model is the only thing loaded).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).with_name("results") / "wording.json"


@dataclass(frozen=True)
class Reading:
    """One request, as meant and as read."""

    scenario: str
    wording: str
    instruction: str
    parse_ok: bool
    understood_ok: bool
    why: str  # '' when understood


def read_request(drawn, understand) -> Reading:
    """Compare the parse of ``drawn``'s instruction (a ``RandomScenario``) with its intended meaning;
    ``understand``: phrase -> catalogue category or None (the detector's text side)."""
    from server.agents.parsing import InstructionError, parse_instruction

    want = drawn.intended
    text = drawn.scenario.requests[0].instruction
    try:
        got = parse_instruction(text)
    except InstructionError as exc:
        return Reading(drawn.scenario.name, drawn.wording, text, False, False, f"parse error: {exc}")
    misses = []
    if got.task != want.task:
        misses.append(f"task {got.task} (meant {want.task})")
    if tuple(got.targets) != want.targets:
        misses.append(f"targets {got.targets} (meant {list(want.targets)})")
    if not want.then_land and got.ordered != want.ordered:
        misses.append(f"ordered {got.ordered} (meant {want.ordered})")
    if got.then_land != want.then_land:
        misses.append(f"then_land {got.then_land} (meant {want.then_land})")
    if (got.reference or None) != want.reference:
        misses.append(f"reference {got.reference!r} (meant {want.reference!r})")
    parse_ok = not misses
    if parse_ok:
        pairs = list(zip(want.targets, want.kinds))
        if want.reference:
            from world.catalogue import resolve_name
            pairs.append((want.reference, resolve_name(want.reference)))
        for phrase, kind in pairs:
            cat = understand(phrase)
            if cat != kind:
                misses.append(f"'{phrase}' understood as {cat} (meant {kind})")
    return Reading(drawn.scenario.name, drawn.wording, text, parse_ok, not misses, "; ".join(misses))


def _rate(xs: list[bool]) -> float | None:
    return round(sum(xs) / len(xs), 4) if xs else None


def report(readings: list[Reading], *, seed: int, detector: str, wall_s: float) -> dict[str, Any]:
    from sim.random_scenarios import WORDINGS

    table = {}
    for kind in WORDINGS:
        rows = [r for r in readings if r.wording == kind]
        if rows:
            table[kind] = {"requests": len(rows), "parse_rate": _rate([r.parse_ok for r in rows]),
                           "understood_rate": _rate([r.understood_ok for r in rows])}
    metrics = {"wording_requests": len(readings), "wording_seed": seed,
               "wording_parse_rate": _rate([r.parse_ok for r in readings]),
               "wording_understood_rate": _rate([r.understood_ok for r in readings]),
               **{f"wording_parse_rate_{k}": v["parse_rate"] for k, v in table.items()},
               **{f"wording_understood_rate_{k}": v["understood_rate"] for k, v in table.items()},
               "wall_s": round(wall_s, 2)}
    return {"benchmark": "wording", "agent": "offline", "detector": detector, "seed": seed, "metrics": metrics,
            "wording_kinds": table,
            "misses": [{"scenario": r.scenario, "wording": r.wording, "instruction": r.instruction, "why": r.why}
                       for r in readings if not r.understood_ok]}


def table_text(rep: dict[str, Any]) -> str:
    def pct(v):
        return "-" if v is None else f"{100 * v:.1f} %"
    m = rep["metrics"]
    head = (f"bench wording: {m['wording_requests']} generated requests (seed {m['wording_seed']}), offline parser, "
            f"{rep['detector']} detector's text side")
    lines = [head, f"{'wording kind':<14}{'requests':>9}{'parse':>9}{'understood':>12}"]
    lines += [f"  {k:<12}{v['requests']:>9}{pct(v['parse_rate']):>9}{pct(v['understood_rate']):>12}"
              for k, v in rep["wording_kinds"].items()]
    lines.append(f"  {'all':<12}{m['wording_requests']:>9}{pct(m['wording_parse_rate']):>9}"
                 f"{pct(m['wording_understood_rate']):>12}")
    lines += [f"MISS {x['scenario']} ({x['wording']}) {x['instruction']!r}: {x['why']}" for x in rep["misses"][:20]]
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--random", type=int, default=200, metavar="N", help="generated requests (default %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="family of the generated scenarios (default 0)")
    parser.add_argument("--json", type=Path, default=RESULTS, help="result file (default: %(default)s)")


def run(args: argparse.Namespace) -> int:
    from sim.random_scenarios import random_scenario
    from tools.context import ToolConfig
    from tools.detection import make_detector

    if args.random < 1:
        print("error: --random must be >= 1", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    det = make_detector(ToolConfig())
    readings = [read_request(random_scenario(args.seed, i), lambda p: det.understand(p).category)
                for i in range(args.random)]
    rep = report(readings, seed=args.seed, detector=det.name, wall_s=time.perf_counter() - t0)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(rep, indent=1) + "\n", encoding="utf-8")
    print(table_text(rep))
    print(f"wrote {args.json}", file=sys.stderr)
    return 0
