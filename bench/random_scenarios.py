"""``bench scenarios --random N --seed S``: procedurally generated scenarios, same pipeline and judge.

Each of the N scenarios (``sim.random_scenarios``) is one trial of one request, run by ``bench.scenarios.run_trial``
and judged by ``judge_request`` (plus ``judge_absent`` for targets that are not in the scene). Results go to
``bench/results/scenarios_random.json`` (flat keys under "metrics"; per-category tables under "categories";
every trial record) and a bar chart beside it; the paper's four scenarios keep their own file and rows.
"""

from __future__ import annotations

import asyncio
import json
import sys
import time
from pathlib import Path
from typing import Any

from bench.scenarios import _json_default, checkpoint_rows, summarize, write_report


def run_random(args, *, agent_factory, shared, settings) -> int:
    from bench.scenarios import run_trial
    from sim.random_scenarios import random_scenario

    wall0 = time.perf_counter()
    records: list[dict[str, Any]] = []
    checkpoint = args.json.with_suffix(".partial.jsonl")
    done = _load_checkpoint(checkpoint) if args.resume else {}
    if not args.resume:
        checkpoint.unlink(missing_ok=True)
    checkpoint.parent.mkdir(parents=True, exist_ok=True)
    first = getattr(args, "first_trial", 0)  # a shard of a long run: scenarios first .. first + N - 1
    for i in range(first, first + args.random):
        drawn = random_scenario(args.seed, i)
        name = drawn.scenario.name
        if name in done:
            records.append(done[name])
            continue
        try:
            rec = asyncio.run(run_trial(drawn.scenario, 0, agent_factory=agent_factory, agent_name=args.agent,
                                        shared=shared, settings=settings))
        except Exception as exc:  # one broken trial is a failed trial, not a lost benchmark
            rec = {"trial": 0, "success": False, "requests": [], "wall_s": None,
                   "error": f"{type(exc).__name__}: {exc}"}
        rec.update(scenario=name, wording=drawn.wording, target_kinds=list(drawn.target_kinds),
                   instruction=drawn.scenario.requests[0].instruction)
        records.append(rec)
        with checkpoint.open("a", encoding="utf-8") as f:
            f.write(json.dumps(rec, default=_json_default) + "\n")
        why = "; ".join(r for q in rec["requests"] for r in q["reasons"]) or rec.get("error", "")
        print(f"[{i + 1 - first}/{args.random}] {name} {drawn.wording:<10} {'ok  ' if rec['success'] else 'FAIL'} "
              f"{rec.get('wall_s')} s  {rec['instruction']!r} {why[:160]}", file=sys.stderr, flush=True)
    wall = time.perf_counter() - wall0
    if done:  # resumed (or merged shards): the wall time is the sum of the trials'
        wall = sum(r.get("wall_s") or 0.0 for r in records)
    report = random_report(records, args, wall=wall)
    return write_report(report, args, checkpoint, plot=plot_categories, table=random_table)


def _load_checkpoint(path: Path) -> dict[str, dict[str, Any]]:
    return {rec["scenario"]: rec for rec in checkpoint_rows(path)}


def _rate(xs: list[bool]) -> float | None:
    return round(sum(xs) / len(xs), 4) if xs else None


def category_table(records: list[dict[str, Any]], key: str) -> dict[str, dict[str, Any]]:
    """Per value of ``key`` ('wording': one per trial; 'target_kinds': a trial counts under each of its kinds)."""
    from sim.random_scenarios import TARGET_KINDS, WORDINGS

    names = WORDINGS if key == "wording" else TARGET_KINDS
    out = {}
    for name in names:
        rows = [r for r in records if (r[key] == name if key == "wording" else name in r[key])]
        if rows:
            out[name] = {"trials": len(rows), "success_rate": _rate([r["success"] for r in rows])}
    return out


# what a trial's record says when a limit on the wall clock, not on the simulated one, ended it: the machine was
# too loaded for the sim to keep pace (the leg's wall-clock guard, the take-off wait of ``observe``, a reply wait)
WALL_CLOCK_LIMITS = ("wall-clock guard", "did not finish within", "no reply within")


def ended_by_wall_clock(rec: dict[str, Any]) -> bool:
    """A failed trial that a wall-clock limit ended (counted apart: it measures the machine's load)."""
    if rec["success"]:
        return False
    text = json.dumps([rec.get("error"), [(q.get("reply"), q.get("reasons")) for q in rec["requests"]]])
    return any(s in text for s in WALL_CLOCK_LIMITS)


def random_report(records: list[dict[str, Any]], args, *, wall: float) -> dict[str, Any]:
    ran = [r for r in records if r["requests"]]
    overall = summarize(ran)
    refusals = [q["refusal_ok"] for r in ran for q in r["requests"] if q.get("absent")]
    by_wording, by_target = category_table(records, "wording"), category_table(records, "target_kinds")
    metrics = {
        "random_trials": len(records),
        "random_seed": args.seed,
        "random_success_rate": _rate([r["success"] for r in records]),
        "random_collisions": overall.get("collisions"),
        "random_diffusion_leg_rate": overall.get("trajectory_generation_rate"),
        "random_refusals_correct_rate": _rate(refusals),
        "random_trials_crashed": len(records) - len(ran),
        "random_failures_wall_clock": sum(ended_by_wall_clock(r) for r in records),
        "random_success_rate_without_wall_clock_failures": _rate([r["success"] for r in records
                                                                  if not ended_by_wall_clock(r)]),
        **{f"random_success_rate_wording_{k}": v["success_rate"] for k, v in by_wording.items()},
        **{f"random_success_rate_target_{k}": v["success_rate"] for k, v in by_target.items()},
        "wall_s": round(wall, 1),
    }
    failures = [{"scenario": r["scenario"], "wording": r["wording"], "instruction": r["instruction"],
                 "reasons": [x for q in r["requests"] for x in q["reasons"]] or [r.get("error")]}
                for r in records if not r["success"]]
    return {"benchmark": "scenarios_random", "agent": args.agent, "seed": args.seed, "clock": "sim",
            "metrics": metrics, "categories": {"wording": by_wording, "target_kind": by_target},
            "overall": overall, "failures": failures, "trials": records}


def random_table(report: dict[str, Any]) -> str:
    m = report["metrics"]

    def pct(v):
        return "-" if v is None else f"{100 * v:.0f} %"
    lines = [f"bench scenarios --random {m['random_trials']} --seed {m['random_seed']}: agent {report['agent']}, "
             "one request per generated scenario, simulated clock",
             f"success {pct(m['random_success_rate'])}; collisions {m['random_collisions']}; diffusion-planned legs "
             f"{pct(m['random_diffusion_leg_rate'])}; refusals correct {pct(m['random_refusals_correct_rate'])}; "
             f"crashed {m['random_trials_crashed']}; wall {m['wall_s']} s",
             f"failures a wall-clock limit ended (load): {m['random_failures_wall_clock']}; success without them "
             f"{pct(m['random_success_rate_without_wall_clock_failures'])}"]
    for title, table in (("wording kind", report["categories"]["wording"]),
                         ("target kind", report["categories"]["target_kind"])):
        lines.append(f"{title:<14}{'trials':>8}{'success':>9}")
        lines += [f"  {k:<12}{v['trials']:>8}{pct(v['success_rate']):>9}" for k, v in table.items()]
    for f in report["failures"][:15]:
        lines.append(f"FAIL {f['scenario']} ({f['wording']}) {f['instruction']!r}: {'; '.join(map(str, f['reasons']))[:200]}")
    return "\n".join(lines)


def plot_categories(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tables = [("wording kind", report["categories"]["wording"]), ("target kind", report["categories"]["target_kind"])]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), dpi=120, gridspec_kw={"width_ratios": [7, 4]})
    for ax, (title, table) in zip(axes, tables):
        names = list(table)
        vals = [100 * (table[n]["success_rate"] or 0) for n in names]
        bars = ax.bar(range(len(names)), vals, color="#2b7bba")
        ax.bar_label(bars, labels=[f"{v:.0f}\n(n={table[n]['trials']})" for v, n in zip(vals, names)], fontsize=7)
        ax.set_xticks(range(len(names)), names, rotation=20, fontsize=8)
        ax.set_ylim(0, 130)
        ax.set_title(f"success by {title}", fontsize=9)
    axes[0].set_ylabel("success rate [%]")
    m = report["metrics"]
    fig.suptitle(f"Random scenarios: N={m['random_trials']}, seed {m['random_seed']}, "
                 f"overall {100 * (m['random_success_rate'] or 0):.0f} %", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
