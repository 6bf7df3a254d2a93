"""``agentic-diffusion bench detector``: the offline detector's grounding accuracy and latency.

Held-out renders (scene seeds from 100000, never used in training) of both views. A query is (image, category
present in it with at least one instance >= 50 % visible and >= 20 px; the image border hides an object as an
occluder does, so an object cut by the border to a sliver is not asked for); it succeeds
when the detector's best box for the phrase has IoU >= 0.5 with an instance of that category ("right object")
and score >= 0.3. Run with the
category's name and, separately, with held-out paraphrases (not in the detector's vocabulary unless marked).
False positives: queries for paper objects absent from the image that still return a box.
Side by side, the text side: the sentence-embedding matcher vs exact vocabulary lookup (the baseline).
FPV queries pass the image's depth (``fpv_depth`` of the renders) to ``detect``: depth weights use it (and are
also scored on FPV without it), RGB weights ignore it.
Latency: wall time of ``detect(image, [phrase])`` per image on one CPU thread (network + decoding; the phrase
embedding is cached after its first use and timed separately).

    agentic-diffusion bench detector [--scenes 150] [--data renders.npz] [--baseline-weights old.pt]
                                     [--json bench/results/detector.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from bench.judging import grounding_queries
from training.detector_dataset import view_images

RESULTS = Path(__file__).resolve().parent / "results"

# Paraphrases a person might type, per paper object. None of these is a vocabulary name unless marked (*).
PARAPHRASES: dict[str, list[str]] = {
    "blue_box": ["blue storage box", "the blue carton", "azure box"],
    "black_box": ["black storage box", "dark crate", "the black carton"],
    "fire_extinguisher": ["extinguisher*", "fire-extinguisher*", "fire extinguisher bottle", "red fire extinguisher"],
    "drawer": ["set of drawers", "drawer cabinet", "the dresser*"],
    "briefcase": ["suitcase*", "business case", "work briefcase"],
    "vacuum_cleaner": ["hoover*", "vacuum machine", "floor vacuum"],
    "heater": ["portable heater", "room heater", "radiator heater"],
    "water_can": ["watering can*", "plastic water can", "garden watering can"],
    "landing_site": ["landing pad*", "drone landing platform", "landing platform"],
    "person": ["human*", "standing person", "pedestrian"],
    "medical_bag": ["first aid kit*", "emergency medical bag", "first-aid box"],
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenes", type=int, default=150, help="held-out scenes (1 top + 2 FPV images each)")
    p.add_argument("--seed0", type=int, default=100000, help="first held-out scene seed")
    p.add_argument("--weights", default=None, help="detector weights (default: the bundled file)")
    p.add_argument("--baseline-weights", default=None,
                   help="also score these weights (e.g. the previous file) on the same images, side by side")
    p.add_argument("--data", default=None, help="a cached .npz from training.detector_dataset.build(n, --seed0) "
                   "(optional; its scene count replaces --scenes)")
    p.add_argument("--threshold", type=float, default=0.3)
    p.add_argument("--json", default=str(RESULTS / "detector.json"))
    p.add_argument("--png", default=str(RESULTS / "detector.png"))


def evaluate(det, d: dict, threshold: float, phrase_fn, view: str, only: set[str] | None = None,
             use_depth: bool = True, border_hides: bool = True):
    from tools.detection.base import box_iou

    cats = [str(c) for c in d["categories"]]
    images, depths = view_images(d, view, use_depth)
    per_cat: dict[str, list[int]] = {}
    lat = []
    for i, cat, boxes in grounding_queries(d, view, cats, border_hides=border_hides):
        if only is not None and cat not in only:
            continue
        for phrase in phrase_fn(cat):
            det.understand(phrase)  # warm the phrase cache: latency below is per image, not per new phrase
            t0 = time.perf_counter()
            dets = det.detect(images[i], [phrase], threshold=threshold, depth=None if depths is None else depths[i])
            det._last = None  # time the network every query (no per-image cache)
            lat.append(time.perf_counter() - t0)
            ok = bool(dets) and max(box_iou(dets[0].box, b) for b in boxes) >= 0.5
            per_cat.setdefault(cat, []).append(int(ok))
    n = sum(len(v) for v in per_cat.values())
    acc = sum(sum(v) for v in per_cat.values()) / max(n, 1)
    return {"accuracy": round(acc, 4), "queries": n,
            "per_category": {c: round(float(np.mean(v)), 3) for c, v in sorted(per_cat.items())},
            "latency_ms_mean": round(1e3 * float(np.mean(lat)), 2) if lat else None,
            "latency_ms_p95": round(1e3 * float(np.percentile(lat, 95)), 2) if lat else None}


def false_positives(det, d: dict, threshold: float, view: str, only: list[str]) -> dict:
    """For each image and each paper object absent from it: does the detector still report a box?"""
    cats = [str(c) for c in d["categories"]]
    images, depths = view_images(d, view)
    present: dict[int, set] = {}
    for i, c in zip(d[f"{view}_img"], d[f"{view}_cat"]):
        present.setdefault(int(i), set()).add(cats[int(c)])
    n = fp = 0
    for i in range(len(images)):
        for cat in only:
            if cat in present.get(i, set()):
                continue
            n += 1
            fp += bool(det.detect(images[i], [det.matcher.display_name(cat)], threshold=threshold,
                                  depth=None if depths is None else depths[i]))
    return {"queries": n, "false_positive_rate": round(fp / max(n, 1), 4)}


def text_side(det) -> dict:
    """Paraphrase -> category accuracy: the embedding matcher vs exact vocabulary lookup (baseline)."""
    from tools.detection.text import normalize_phrase

    vocab_names = {n: c for c, names in det.matcher.vocabulary.items() for n in names}
    rows, emb_ok, exact_ok = [], 0, 0
    t_new = []
    for cat, phrases in PARAPHRASES.items():
        for p in phrases:
            in_vocab = p.endswith("*")
            p = p.rstrip("*")
            t0 = time.perf_counter()
            got = det.understand(p).category
            t_new.append(time.perf_counter() - t0)
            exact = vocab_names.get(normalize_phrase(p))
            emb_ok += got == cat
            exact_ok += exact == cat
            rows.append({"phrase": p, "category": cat, "in_vocabulary": in_vocab, "embedding": got, "exact": exact})
    unknown = ["spaceship", "the moon", "a banana"]
    rejected = sum(det.understand(u).category is None for u in unknown)
    n = len(rows)
    return {"n": n, "embedding_accuracy": round(emb_ok / n, 4), "exact_lookup_accuracy": round(exact_ok / n, 4),
            "unknown_rejected": f"{rejected}/{len(unknown)}", "rows": rows,
            "phrase_embed_ms_median": round(1e3 * float(np.median(t_new)), 2)}


def _plot(det, d, path: str, threshold: float) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    fig, axes = plt.subplots(2, 3, figsize=(12, 7))
    cats = [str(c) for c in d["categories"]]
    for ax, (view, k) in zip(axes.ravel(), [("top", 0), ("top", 1), ("top", 2), ("fpv", 0), ("fpv", 1), ("fpv", 2)]):
        images, depths = view_images(d, view)
        img = images[k]
        ax.imshow(img)
        present = sorted({cats[int(c)] for i, c in zip(d[f"{view}_img"], d[f"{view}_cat"]) if i == k})
        for cat in present:
            for det_ in det.detect(img, [det.matcher.display_name(cat)], threshold=threshold,
                                   depth=None if depths is None else depths[k])[:1]:
                r0, c0, r1, c1 = det_.box
                ax.add_patch(Rectangle((c0 - 0.5, r0 - 0.5), c1 - c0, r1 - r0, fill=False, color="yellow", lw=1.5))
                ax.text(c0, r0 - 1, f"{cat} {det_.score:.2f}", color="yellow", fontsize=6)
        ax.set_title(f"{view} #{k}")
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def score_view(det, d: dict, threshold: float, view: str, paper: set[str], *, all_categories: bool = True) -> dict:
    """One detector's scores on one view: paper objects by name and by paraphrase, [every category by name],
    and boxes it draws for paper objects that are absent."""
    def name(c):
        return [det.matcher.display_name(c)]

    def para(c):
        return [p.rstrip("*") for p in PARAPHRASES.get(c, [])]

    out = {"paper_objects_names": evaluate(det, d, threshold, name, view, paper),
           "paper_objects_paraphrases": evaluate(det, d, threshold, para, view, paper)}
    if all_categories:
        out["all_categories_names"] = evaluate(det, d, threshold, name, view, None)
    if f"{view}_inframe" in d:  # the looser query set: objects cut by the border to a sliver count too
        out["paper_objects_names_cut_by_border"] = evaluate(det, d, threshold, name, view, paper, border_hides=False)
    if view == "fpv" and det.uses_depth:  # what the depth channel is worth: the same weights, depth withheld
        out["paper_objects_names_without_depth"] = evaluate(det, d, threshold, name, view, paper, use_depth=False)
    out["absent_paper_objects"] = false_positives(det, d, threshold, view, sorted(paper))
    return out


def metrics_of(res: dict) -> dict:
    """The flat headline figures of a result (the ``"metrics"`` object every benchmark JSON carries): per view and
    query set, accuracy and mean latency; the rate of boxes for absent objects; whether the targets are met."""
    m = {"meets_targets": res["meets_targets"]}
    for view in ("top", "fpv"):
        for name, row in res[view].items():
            if not isinstance(row, dict):
                continue
            if "accuracy" in row:
                m[f"{view}_{name}_accuracy"] = row["accuracy"]
            if "latency_ms_mean" in row:
                m[f"{view}_{name}_latency_ms_mean"] = row["latency_ms_mean"]
            if "false_positive_rate" in row:
                m[f"{view}_{name}_false_positive_rate"] = row["false_positive_rate"]
        if "baseline" in res and view in res["baseline"]:
            for name, row in res["baseline"][view].items():
                for k in ("accuracy", "false_positive_rate"):
                    if isinstance(row, dict) and k in row:
                        m[f"baseline_{view}_{name}_{k}"] = row[k]
    return m


def run(args) -> int:
    import torch

    torch.set_num_threads(1)
    from tools.detection.offline import OfflineDetector
    from training.detector_dataset import build
    from world.catalogue import PAPER_TARGETS

    det = OfflineDetector.load(args.weights)
    t0 = time.perf_counter()
    if args.data:
        d = dict(np.load(args.data))
    else:
        d = build(args.scenes, args.seed0, fpv_per_scene=2, with_visibility=True, desc="held-out renders")
    render_s = time.perf_counter() - t0
    n_scenes = int(len(d["top_images"]))  # one top image per scene
    paper = set(PAPER_TARGETS)
    res = {"threshold": args.threshold, "iou": 0.5, "held_out_scene_seeds": [args.seed0, args.seed0 + n_scenes - 1],
           "data": args.data or "rendered in this run",
           "images": {"top": int(len(d["top_images"])), "fpv": int(len(d["fpv_images"]))},
           "torch_threads": 1, "weights_info": det.info, "depth_input": det.uses_depth}
    table = []
    for view in ("top", "fpv"):
        res[view] = score_view(det, d, args.threshold, view, paper)
        for k, v in res[view].items():
            if k == "absent_paper_objects":
                continue
            table.append((view, k, v["queries"], v["accuracy"], v["latency_ms_mean"], v["latency_ms_p95"]))
    if args.baseline_weights:
        base = OfflineDetector.load(args.baseline_weights)
        res["baseline"] = {"weights": args.baseline_weights, "weights_info": base.info,
                           "depth_input": base.uses_depth}
        for view in ("top", "fpv"):
            res["baseline"][view] = score_view(base, d, args.threshold, view, paper, all_categories=False)
    res["text"] = text_side(det)
    res["targets"] = {"accuracy_paper_objects": 0.95, "latency_ms": 50}
    res["meets_targets"] = all(res[v][k]["accuracy"] >= 0.95 for v in ("top", "fpv")
                               for k in ("paper_objects_names", "paper_objects_paraphrases")) and \
        all(res[v]["paper_objects_names"]["latency_ms_mean"] <= 50 for v in ("top", "fpv"))
    print(f"held-out renders: {res['images']} ({render_s:.0f} s to render)")
    print(f"{'view':<5} {'query set':<34} {'n':>5} {'acc':>7} {'ms mean':>8} {'ms p95':>8}")
    for row in table:
        print(f"{row[0]:<5} {row[1]:<34} {row[2]:>5} {row[3]:>7.3f} {row[4]:>8.2f} {row[5]:>8.2f}")
    t = res["text"]
    print(f"text side on {t['n']} paraphrases: embedding {t['embedding_accuracy']:.3f} vs exact lookup "
          f"{t['exact_lookup_accuracy']:.3f} (baseline); unknown phrases rejected {t['unknown_rejected']}")
    for view in ("top", "fpv"):
        a = res[view]["absent_paper_objects"]
        print(f"{view}: a box for an absent paper object in {a['false_positive_rate']:.1%} of {a['queries']} queries")
        print(f"{view} per category (names):", res[view]["paper_objects_names"]["per_category"])
    if "baseline" in res:
        b = res["baseline"]
        print(f"side by side with {b['weights']} (same images, same text side):")
        print(f"{'view':<5} {'query set':<34} {'baseline':>9} {'new':>7}")
        for view in ("top", "fpv"):
            for k in ("paper_objects_names", "paper_objects_paraphrases", "paper_objects_names_cut_by_border"):
                if k in b[view]:
                    print(f"{view:<5} {k:<34} {b[view][k]['accuracy']:>9.3f} {res[view][k]['accuracy']:>7.3f}")
            print(f"{view:<5} {'absent object -> a box':<34} {b[view]['absent_paper_objects']['false_positive_rate']:>9.3f} "
                  f"{res[view]['absent_paper_objects']['false_positive_rate']:>7.3f}")
    print("meets targets:", res["meets_targets"])
    res = {"metrics": metrics_of(res), **res}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(res, indent=1))
    if args.png:
        _plot(det, d, args.png, args.threshold)
    print(f"wrote {args.json}" + (f" and {args.png}" if args.png else ""))
    return 0
