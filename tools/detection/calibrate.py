"""Per-category score calibration of the offline detector on a VALIDATION split (never the benchmark's).

The heat-map peak of a large object (a drawer, a heater) is lower than a small one's, so one threshold (the
paper's 0.3, set for Grounding DINO) misses big objects that are boxed correctly. For each category k this
picks the threshold t_k on the validation renders at which boxes for that category, asked for in images that
do not contain it, pass no more often than ``max_fp`` (false positives), and maps scores with the monotone
power s' = s ** g_k, g_k = log(0.3) / log(t_k), so that t_k lands on 0.3: the configured threshold keeps its
meaning and ordering within a category is unchanged. t_k is clipped to [0.08, 0.6].

    python -m tools.detection.calibrate --weights tools/weights/offline_detector.pt --data /tmp/ad_det/val.npz
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch

from tools.detection.base import box_iou


def calibrate(det, d: dict, *, max_fp: float = 0.04, target: float = 0.3) -> dict[str, dict]:
    cats = [str(c) for c in d["categories"]]
    det.calibration = {}
    out: dict[str, dict] = {}
    tp: dict[str, list[float]] = {c: [] for c in cats}
    fp: dict[str, list[float]] = {c: [] for c in cats}
    for view in ("top", "fpv"):
        images = d[f"{view}_images"]
        present: dict[int, dict[str, list]] = {}
        for i, box, c in zip(d[f"{view}_img"], d[f"{view}_box"], d[f"{view}_cat"]):
            present.setdefault(int(i), {}).setdefault(cats[int(c)], []).append(tuple(map(float, box)))
        for i in range(len(images)):
            found = det.detect_categories(images[i], cats, threshold=0.01)
            for c in cats:
                best = found[c][0] if found[c] else None
                if c in present.get(i, {}):
                    if best is not None and max(box_iou(best[0], b) for b in present[i][c]) >= 0.5:
                        tp[c].append(best[1])
                else:
                    fp[c].append(best[1] if best is not None else 0.0)
    for c in cats:
        f = np.sort(np.asarray(fp[c] or [0.0]))
        t = float(np.quantile(f, 1.0 - max_fp)) if len(f) else target
        t = float(np.clip(t + 1e-3, 0.08, 0.6))
        g = math.log(target) / math.log(t)
        recall = float(np.mean(np.asarray(tp[c]) >= t)) if tp[c] else float("nan")
        out[c] = {"threshold": round(t, 4), "gamma": round(g, 4), "val_tp_recall": round(recall, 3),
                  "val_tp": len(tp[c]), "val_absent": len(fp[c])}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", default=None, help="write calibrated weights here (default: in place)")
    ap.add_argument("--max-fp", type=float, default=0.04)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    from tools.detection.offline import OfflineDetector

    det = OfflineDetector.load(args.weights)
    cal = calibrate(det, dict(np.load(args.data)), max_fp=args.max_fp)
    for c, v in cal.items():
        print(f"{c:<18} t={v['threshold']:.3f} gamma={v['gamma']:.2f} val recall {v['val_tp_recall']}")
    ckpt = torch.load(args.weights, map_location="cpu", weights_only=False)
    ckpt["calibration"] = {c: v["gamma"] for c, v in cal.items()}
    ckpt.setdefault("info", {})["calibration"] = cal
    torch.save(ckpt, args.out or args.weights)
    print("wrote", args.out or args.weights)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
