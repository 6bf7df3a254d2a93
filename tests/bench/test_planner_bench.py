"""bench planner: the top view's success test (bench/judging.py), the metric keys, and a smoke run on the MovingAI
test maps."""

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from bench.judging import Verdict, judge_px
from bench.planner import QueryRow, add_arguments, run, summarize
from planners import weights_path

MAPS = Path(__file__).parent / "data" / "movingai"


def _query():
    occ = np.zeros((16, 16), bool)
    occ[8, :12] = True
    return {"start": np.array([2.0, 2.0]), "goal": np.array([13.0, 2.0]), "occupancy": occ}


def test_judge_px_applies_the_issue_criteria():
    q = _query()
    clear = np.ones((16, 16))
    around = np.array([[2, 2], [2, 13], [13, 13], [13, 2]], float)  # around the wall's open end
    dense = np.concatenate([a + (b - a) * np.linspace(0, 1, 12)[:, None] for a, b in zip(around[:-1], around[1:])])
    ok = judge_px(dense, q, astar_len=33.0, clearance=clear)
    assert ok.ok and ok.ratio == pytest.approx(1.0)
    assert judge_px(dense, q, astar_len=20.0, clearance=clear).why.startswith("too long")
    through = np.stack([np.linspace(2, 13, 12), np.full(12, 2.0)], 1)
    assert judge_px(through, q, astar_len=11.0, clearance=clear).why == "collides"
    short = dense[:-3]
    assert judge_px(short, q, astar_len=33.0, clearance=clear).why == "misses an end"
    assert not judge_px(None, q, astar_len=33.0, clearance=clear).ok


def test_summary_has_the_issue_keys():
    rows = [QueryRow(str(i), sel=Verdict(i != 3, "", ratio=1.0 + 0.01 * i, clear=2.0), raw=Verdict(i % 2 == 0, ""),
                     ms=10.0 + i) for i in range(4)]
    m = summarize("fast", rows)
    assert m["fast_success_rate"] == 0.75 and m["fast_raw_success_rate"] == 0.5
    assert m["fast_length_ratio_median"] == pytest.approx(1.01) and m["fast_latency_ms_median"] == 11.5


def test_bench_smoke_on_movingai_maps(tmp_path):
    if not weights_path("topview").exists():
        pytest.skip(f"no committed top-view weights at {weights_path('topview')}")
    p = argparse.ArgumentParser()
    add_arguments(p)
    out = tmp_path / "b.json"
    args = p.parse_args(["--movingai", str(MAPS / "public"), str(MAPS / "generated"), "--pairs-per-map", "1",
                         "--limit", "2", "--ddpm-limit", "1",
                         "--candidates", "2", "--json", str(out), "--no-progress",
                         "--baseline-weights", str(weights_path("topview"))])
    assert run(args) == 0
    d = json.loads(out.read_text())
    for k in ("fast_success_rate", "fast_raw_success_rate", "fast_length_ratio_median", "fast_latency_ms_median",
              "ddpm_success_rate", "ddpm_latency_ms_median", "astar_latency_ms_median", "n_queries"):
        assert k in d["metrics"]
    assert d["metrics"]["n_queries"] == 2 and out.with_suffix(".png").exists()
    # the baseline row plans the same queries with the same seeds: the same weights give the same result
    m = d["metrics"]
    assert m["baseline_n"] == 2 and m["baseline_success_rate"] == m["fast_success_rate"]
    assert m["baseline_raw_success_rate"] == m["fast_raw_success_rate"]
    # per map style, from the file names (the first two files: Berlin_1_256 and maze-128-128-10)
    assert m["n_queries_street"] == 1 and m["n_queries_maze"] == 1
    assert m["baseline_success_rate_maze"] == m["fast_success_rate_maze"]
    assert out.with_name("b_per_kind.png").exists()
