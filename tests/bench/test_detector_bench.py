"""``bench detector`` end to end on a few freshly rendered held-out scenes: its rows, the query sets' relation,
and the side-by-side baseline."""

from __future__ import annotations

import argparse
import json

from bench import detector as bench_detector
from tools.detection.offline import DEFAULT_WEIGHTS


def test_detector_bench_rows_and_baseline(tmp_path):
    p = argparse.ArgumentParser()
    bench_detector.add_arguments(p)
    out = tmp_path / "d.json"
    args = p.parse_args(["--scenes", "3", "--seed0", "100000", "--baseline-weights", str(DEFAULT_WEIGHTS),
                         "--json", str(out), "--png", str(tmp_path / "d.png")])
    assert bench_detector.run(args) == 0
    res = json.loads(out.read_text())
    assert (tmp_path / "d.png").exists() and res["images"] == {"top": 3, "fpv": 6}
    for view in ("top", "fpv"):
        names, cut = res[view]["paper_objects_names"], res[view]["paper_objects_names_cut_by_border"]
        assert names["queries"] > 0 and 0.0 <= names["accuracy"] <= 1.0
        assert cut["queries"] >= names["queries"]  # objects cut by the border are added, none taken away
        # the same weights as the baseline: the same answers on the same images
        assert res["baseline"][view]["paper_objects_names"]["accuracy"] == names["accuracy"]
        assert res["baseline"][view]["absent_paper_objects"] == res[view]["absent_paper_objects"]
