"""``bench compare``: two result files, metric by metric."""

from __future__ import annotations

import argparse
import json

from bench.compare import add_arguments, run


def _args(*argv):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args([str(a) for a in argv])


def test_shared_numeric_metrics_are_compared_and_written(tmp_path, capsys):
    before, after, out = tmp_path / "b.json", tmp_path / "a.json", tmp_path / "c.json"
    before.write_text(json.dumps({"metrics": {"p99_ms": 2.0, "rate": 0.5, "name": "x", "only_before": 1}}))
    after.write_text(json.dumps({"metrics": {"p99_ms": 3.0, "rate": 0.5, "name": "y", "only_after": 1}}))
    assert run(_args(before, after, "--json", out)) == 0
    table = capsys.readouterr().out
    assert "p99_ms" in table and "1.500  <-" in table and "only_before" not in table and "name" not in table
    m = json.loads(out.read_text())["metrics"]
    assert m == {"p99_ms_before": 2.0, "p99_ms_after": 3.0, "p99_ms_ratio": 1.5,
                 "rate_before": 0.5, "rate_after": 0.5, "rate_ratio": 1.0}


def test_a_file_without_metrics_is_refused_with_why(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"rows": []}))
    assert run(_args(bad, bad)) == 2
    assert "no top-level \"metrics\"" in capsys.readouterr().err


def test_scenario_results_are_compared_trial_by_trial(tmp_path, capsys):
    def result(path, flight_time, wall):
        req = {"success": True, "flight_time_s": flight_time, "wall_s": wall, "planning_latency_s": wall}
        path.write_text(json.dumps({"metrics": {"success_rate": 1.0}, "scenarios": {"s1": {"trials": [
            {"trial": 0, "success": True, "requests": [req]},
            {"trial": 1, "success": True, "requests": [dict(req, flight_time_s=3.0)]}]}}}))

    a, b, c = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "c.json"
    result(a, 5.0, 1.0)
    result(b, 5.0, 9.0)   # only wall-clock fields differ
    result(c, 5.1, 1.0)   # trial 0 flew differently
    out = tmp_path / "out.json"
    assert run(_args(a, b, "--json", out)) == 0
    assert json.loads(out.read_text())["metrics"]["trials_identical"] == 2
    assert run(_args(a, c, "--json", out)) == 0
    m = json.loads(out.read_text())["metrics"]
    assert (m["trials_compared"], m["trials_identical"]) == (2, 1)
    assert "differs: s1 trial 0" in capsys.readouterr().out
