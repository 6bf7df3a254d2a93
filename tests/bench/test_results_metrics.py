"""Every committed benchmark result carries its headline figures as one flat top-level "metrics" object."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

RESULTS = sorted((Path(__file__).resolve().parents[2] / "bench" / "results").glob("*.json"))


@pytest.mark.parametrize("path", RESULTS, ids=[p.name for p in RESULTS])
def test_result_has_flat_metrics(path):
    metrics = json.loads(path.read_text()).get("metrics")
    assert isinstance(metrics, dict) and metrics, f"{path.name}: no top-level 'metrics' object"
    nested = [k for k, v in metrics.items() if isinstance(v, (dict, list))]
    assert not nested, f"{path.name}: metrics must be flat, nested under {nested}"
