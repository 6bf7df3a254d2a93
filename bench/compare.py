"""``agentic-diffusion bench compare BEFORE.json AFTER.json``: two runs of one benchmark, metric by metric.

For a change that must leave a benchmark where it was (a redesign, a dependency bump): run the benchmark on the
code before and after, on the same machine one after the other, then compare their ``"metrics"`` objects. Prints
every numeric metric the two share with the ratio after/before, marks those outside ``--tolerance`` and writes
the table as JSON (``--json``; flat keys ``<metric>_before``, ``<metric>_after``, ``<metric>_ratio`` under
``"metrics"``). Exit status 0 either way: a row outside the tolerance is a place to look, not a verdict (timings on
a shared machine move with its load).

Two ``bench scenarios`` results are also compared trial by trial: every field of every request but the wall-clock
ones (``WALL_CLOCK_FIELDS``), so two runs of one seed on the simulated clock can be shown to fly the same trials
(``trials_compared``, ``trials_identical``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("before", type=Path, help="the benchmark's JSON on the code before the change")
    parser.add_argument("after", type=Path, help="the same benchmark's JSON on the code after it")
    parser.add_argument("--tolerance", type=float, default=0.15, help="relative change to mark (default 0.15)")
    parser.add_argument("--only", nargs="*", default=None, metavar="KEY", help="compare these metrics only")
    parser.add_argument("--json", type=Path, default=None, help="write the comparison here")


def numeric_metrics(path: Path) -> dict[str, float]:
    data = json.loads(path.read_text())
    metrics = data.get("metrics")
    if not isinstance(metrics, dict):
        raise ValueError(f"{path} has no top-level \"metrics\" object: is it a benchmark result?")
    return {k: float(v) for k, v in metrics.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)}


WALL_CLOCK_FIELDS = frozenset({"planning_latency_s", "first_reference_s", "wall_s", "tool_calls"})


def scenario_trials(path: Path) -> dict[tuple[str, int], dict] | None:
    """``bench scenarios`` trials by (scenario, trial): success and requests without wall-clock fields (None for
    another benchmark's file)."""
    scenarios = json.loads(path.read_text()).get("scenarios")
    if not isinstance(scenarios, dict):
        return None
    return {(name, t["trial"]): {"success": t["success"],
                                 "requests": [{k: v for k, v in r.items() if k not in WALL_CLOCK_FIELDS}
                                              for r in t["requests"]]}
            for name, sc in scenarios.items() for t in sc.get("trials", [])}


def compare(before: dict[str, float], after: dict[str, float], keys=None) -> list[tuple[str, float, float, float]]:
    """(metric, before, after, after/before) for every metric both runs have (ratio nan when before is 0)."""
    shared = [k for k in before if k in after and (keys is None or k in keys)]
    return [(k, before[k], after[k], after[k] / before[k] if before[k] else math.nan) for k in shared]


def run(args: argparse.Namespace) -> int:
    try:
        rows = compare(numeric_metrics(args.before), numeric_metrics(args.after), args.only)
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{'metric':48s} {'before':>12s} {'after':>12s} {'after/before':>13s}")
    for k, b, a, r in rows:
        mark = "  <-" if math.isfinite(r) and abs(r - 1.0) > args.tolerance else ""
        print(f"{k:48s} {b:12.4g} {a:12.4g} {r:13.3f}{mark}")
    metrics: dict = {}
    for k, b, a, r in rows:
        metrics.update({f"{k}_before": b, f"{k}_after": a, f"{k}_ratio": r if math.isfinite(r) else None})
    trials_before, trials_after = scenario_trials(args.before), scenario_trials(args.after)
    if trials_before is not None and trials_after is not None:
        shared = [k for k in trials_before if k in trials_after]
        same = [k for k in shared if trials_before[k] == trials_after[k]]
        metrics.update(trials_compared=len(shared), trials_identical=len(same))
        print(f"trials: {len(same)} of {len(shared)} identical in every field but the wall-clock ones")
        for name, trial in sorted(set(shared) - set(same))[:10]:
            print(f"  differs: {name} trial {trial}")
    if args.json is not None:
        args.json.write_text(json.dumps({"benchmark": "compare", "before": str(args.before), "after": str(args.after),
                                         "tolerance": args.tolerance, "metrics": metrics}, indent=1))
    return 0
