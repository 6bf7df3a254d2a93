"""``agentic-diffusion bench compare BEFORE.json AFTER.json``: two runs of one benchmark, metric by metric.

For a change that must leave a benchmark where it was (a redesign, a dependency bump): run the benchmark on the
code before and after, on the same machine one after the other, then compare their ``"metrics"`` objects. Prints
every numeric metric the two share with the ratio after/before, marks those outside ``--tolerance`` and writes
the table as JSON (``--json``; flat keys ``<metric>_before``, ``<metric>_after``, ``<metric>_ratio`` under
``"metrics"``). Exit status 0 either way: a row outside the tolerance is a place to look, not a verdict (timings on
a shared machine move with its load).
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
    if args.json is not None:
        metrics = {}
        for k, b, a, r in rows:
            metrics.update({f"{k}_before": b, f"{k}_after": a, f"{k}_ratio": r if math.isfinite(r) else None})
        args.json.write_text(json.dumps({"benchmark": "compare", "before": str(args.before), "after": str(args.after),
                                         "tolerance": args.tolerance, "metrics": metrics}, indent=1))
    return 0
