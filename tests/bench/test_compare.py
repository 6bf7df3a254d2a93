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
