"""Train the offline detector on simulator renders (CPU, one thread, resumable).

    python -m training.detector_train --data /tmp/ad_det/train.npz --steps 1800 --out tools/weights/offline_detector.pt

Targets at stride 2 (CenterNet): a Gaussian peak per visible instance at its box centre in its category's
heat map (penalty-reduced focal loss), and the distances from the cell centre to the box edges (ltrb, L1 on
log scale) at cells near the centre. Each step trains on a top-view batch and an FPV batch. Augmentation: flips
(top view also 90-degree turns: a map has no up), and for the top view a 2x down-and-up sampling now and then
so lower-resolution cameras look familiar. ``--depth`` trains depth weights (a 4th input channel, see
:mod:`tools.detection.network`): FPV images bring their depth (the same flips as the RGB; ``--depth-dropout`` of
them train without it, so FPV images without depth still work), top-view images the "no depth" value; ``--init``
from RGB weights starts from exactly their function (``with_depth_input``). ``--width C1 C2 C3`` sets the
network's channels; ``--init`` from a narrower file widens it without changing its function (``widen_from``).
Checkpoints every ``--ckpt-every`` steps to ``<out>.ckpt``; a rerun resumes from it.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from tools.detection.network import STRIDE, CenterDetector, cell_centres, encode_depth, with_depth_input
from tools.detection.offline import DEFAULT_WEIGHTS


def _augment(img: np.ndarray, boxes: np.ndarray, rng: np.random.Generator, top: bool,
             depth: np.ndarray | None = None):
    """Random flips / turns (and for the top view resampling) of ``img``, its ``boxes`` and, geometrically
    alike, its optional (H, W) ``depth``. Returns (img, boxes, depth)."""
    H, W = img.shape[:2]
    b = boxes.copy()
    if rng.random() < 0.5:  # horizontal flip
        img, depth = img[:, ::-1], None if depth is None else depth[:, ::-1]
        b[:, [1, 3]] = W - b[:, [3, 1]]
    if top:
        if rng.random() < 0.5:  # vertical flip
            img, depth = img[::-1], None if depth is None else depth[::-1]
            b[:, [0, 2]] = H - b[:, [2, 0]]
        if rng.random() < 0.5:  # transpose (with the flips: all 8 symmetries of the square)
            img, depth = img.swapaxes(0, 1), None if depth is None else depth.T
            b = b[:, [1, 0, 3, 2]]
        if rng.random() < 0.2:  # photometric only (a blurrier camera): depth stays sharp
            s = int(rng.choice([2, 3])) if rng.random() < 0.3 else 2
            small = cv2.resize(np.ascontiguousarray(img), (W // s, H // s), interpolation=cv2.INTER_AREA)
            img = cv2.resize(small, (W, H), interpolation=cv2.INTER_LINEAR)
    return np.ascontiguousarray(img), b, None if depth is None else np.ascontiguousarray(depth)


def _targets(boxes: np.ndarray, cats: np.ndarray, K: int, H: int, W: int):
    """heat (K, h, w) in [0, 1] with exact 1 at centres; ltrb (4, h, w); weight (h, w) for the ltrb loss."""
    h, w = (H + STRIDE - 1) // STRIDE, (W + STRIDE - 1) // STRIDE
    rows, cols = (t.numpy() for t in cell_centres(h, w))
    heat = np.zeros((K, h, w), np.float32)
    ltrb = np.zeros((4, h, w), np.float32)
    wgt = np.zeros((h, w), np.float32)
    area_best = np.full((h, w), np.inf, np.float32)
    for (r0, c0, r1, c1), k in zip(boxes, cats):
        cr, cc = 0.5 * (r0 + r1), 0.5 * (c0 + c1)
        bh, bw = r1 - r0, c1 - c0
        sig = max(0.5, 0.16 * math.sqrt(bh * bw) / STRIDE)
        g = np.exp(-(((rows - cr) / STRIDE) ** 2 + ((cols - cc) / STRIDE) ** 2) / (2 * sig * sig))
        pr, pc = int(np.clip((cr - (STRIDE - 1) / 2) / STRIDE + 0.5, 0, h - 1)), \
            int(np.clip((cc - (STRIDE - 1) / 2) / STRIDE + 0.5, 0, w - 1))
        g[pr, pc] = 1.0
        heat[k] = np.maximum(heat[k], g)
        near = (g > 0.3) & (bh * bw < area_best)
        area_best[near] = bh * bw
        ltrb[0][near] = rows[near] - r0
        ltrb[1][near] = cols[near] - c0
        ltrb[2][near] = r1 - rows[near]
        ltrb[3][near] = c1 - cols[near]
        wgt[near] = np.maximum(wgt[near], g[near])
    ltrb = np.maximum(ltrb, 0.25)
    return heat, ltrb, wgt


def _load_many(paths: list[str]) -> dict[str, np.ndarray]:
    """Concatenate several ``build()`` files (image indices of later files shifted past earlier images)."""
    parts = [np.load(p) for p in paths]
    cats = [str(c) for c in parts[0]["categories"]]
    for p, part in zip(paths, parts):
        if [str(c) for c in part["categories"]] != cats:
            raise ValueError(f"{p} has different categories than {paths[0]}; rebuild it with the same catalogue")
    out: dict[str, np.ndarray] = {"categories": parts[0]["categories"]}
    for v in ("top", "fpv"):
        imgs, idx, offset = [], [], 0
        for part in parts:
            imgs.append(part[f"{v}_images"])
            idx.append(part[f"{v}_img"] + offset)
            offset += len(part[f"{v}_images"])
        out[f"{v}_images"], out[f"{v}_img"] = np.concatenate(imgs), np.concatenate(idx)
        for k in ("box", "cat"):
            out[f"{v}_{k}"] = np.concatenate([part[f"{v}_{k}"] for part in parts])
    if all("fpv_depth" in part for part in parts):
        out["fpv_depth"] = np.concatenate([part["fpv_depth"] for part in parts])
    return out


class ViewData:
    def __init__(self, images: np.ndarray, img_idx: np.ndarray, boxes: np.ndarray, cats: np.ndarray, top: bool,
                 depth: np.ndarray | None = None):
        """``depth``: (N, H, W) metric depth per image, or None (the view has none: "no depth" channel)."""
        self.images, self.top, self.depth = images, top, depth
        order = np.argsort(img_idx, kind="stable")
        img_idx, boxes, cats = img_idx[order], boxes[order], cats[order]
        starts = np.searchsorted(img_idx, np.arange(len(images) + 1))
        self.boxes = [boxes[starts[i]:starts[i + 1]] for i in range(len(images))]
        self.cats = [cats[starts[i]:starts[i + 1]].astype(int) for i in range(len(images))]

    def sampling(self, focus: list[int], weight: float) -> np.ndarray:
        """(N,) probability of drawing each image: ``weight`` x for images holding a ``focus`` category."""
        w = np.array([weight if np.isin(c, focus).any() else 1.0 for c in self.cats]) if focus else np.ones(len(self.cats))
        return w / w.sum()

    def batch(self, idx, rng, K, mean, std, augment=True, with_depth=False, depth_dropout=0.0):
        """Inputs (B, 3 or 4 with ``with_depth``, H, W) and targets; ``depth_dropout``: fraction of images fed
        without their depth."""
        xs, ds, hs, ls, ws = [], [], [], [], []
        for i in idx:
            img, b = (self.images[i], self.boxes[i])
            depth = self.depth[i].astype(np.float32) if with_depth and self.depth is not None else None
            if depth is not None and rng.random() < depth_dropout:
                depth = None
            if augment:
                img, b, depth = _augment(img, b, rng, self.top, depth)
            H, W = img.shape[:2]
            heat, ltrb, wgt = _targets(b, self.cats[i], K, H, W)
            xs.append(img); hs.append(heat); ls.append(ltrb); ws.append(wgt)
            if with_depth:
                ds.append(encode_depth(depth, (H, W)))
        x = torch.from_numpy(np.stack(xs)).permute(0, 3, 1, 2).float() / 255.0
        x = (x - mean.view(1, 3, 1, 1)) / std.view(1, 3, 1, 1)
        if with_depth:
            x = torch.cat([x, torch.from_numpy(np.stack(ds))[:, None]], 1)
        return x, torch.from_numpy(np.stack(hs)), torch.from_numpy(np.stack(ls)), torch.from_numpy(np.stack(ws))


def focal_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss, normalised by the number of peaks."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target.eq(1).float()
    pos_loss = -torch.log(p) * (1 - p) ** 2 * pos
    neg_loss = -torch.log(1 - p) * p ** 2 * (1 - target) ** 4 * (1 - pos)
    return (pos_loss.sum() + neg_loss.sum()) / pos.sum().clamp(min=1.0)


def ltrb_loss(pred: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    l1 = (torch.log(pred + 1.0) - torch.log(target + 1.0)).abs().sum(1)
    return (l1 * weight).sum() / weight.sum().clamp(min=1.0)


def _in_groups(key: str, width, in_channels: int = 3) -> list[int]:
    """Input channel groups of a conv weight (concatenated inputs of the decoder listed in order)."""
    c1, c2, c3 = width
    mod = key.split(".")[0]
    if mod == "stem":
        return [in_channels] if key.startswith("stem.0.") else [c1]
    if mod == "enc2":
        return [c1] if key.startswith("enc2.0.") else [c2]
    if mod == "enc3":
        return [c2] if key.startswith("enc3.0.") else [c3]
    return {"dec2": [c3, c2], "dec1": [c2, c1], "heat": [c1], "ltrb": [c1]}[mod]


def widen_from(model: CenterDetector, old_sd: dict, old_width) -> int:
    """Initialise a (wider) ``model`` from a narrower one's weights (with the same input channels),
    function-preserving (Net2Net with zeros):
    old channels keep their weights, new channels start at the default random init, and the weights from new
    channels into old ones are zero, so the wider net computes exactly what the old one did at step 0.
    Returns the number of tensors copied."""
    new_sd = model.state_dict()
    n = 0
    for k, old in old_sd.items():
        if k not in new_sd:
            continue
        new = new_sd[k].clone()
        if old.shape == new.shape and tuple(old_width) == tuple(model.width):
            new = old.clone()
        elif old.ndim == 4:  # conv (out, in, kh, kw)
            gi_old = _in_groups(k, old_width, model.in_channels)
            gi_new = _in_groups(k, model.width, model.in_channels)
            o = old.shape[0]
            new[:o] = 0.0
            a_old = a_new = 0
            for g_old, g_new in zip(gi_old, gi_new):
                new[:o, a_new:a_new + g_old] = old[:, a_old:a_old + g_old]
                a_old += g_old; a_new += g_new
        elif old.ndim == 1:  # BN params/stats, biases: old channels first
            new[:old.shape[0]] = old
        else:  # num_batches_tracked
            new = old.clone()
        new_sd[k] = new
        n += 1
    model.load_state_dict(new_sd)
    return n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", default=["/tmp/ad_det/train.npz"], help="one or more build() .npz files")
    ap.add_argument("--out", default=str(DEFAULT_WEIGHTS))
    ap.add_argument("--steps", type=int, default=1800)
    ap.add_argument("--batch", type=int, default=16, help="images per view per step")
    ap.add_argument("--fpv-batch", type=int, default=None, help="FPV images per step (default: --batch)")
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--ckpt-every", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--minutes", type=float, default=None,
                    help="wall-clock budget: the cosine LR schedule runs on elapsed time and training stops when it "
                         "is spent (a shared CPU makes step counts a poor clock); --steps is then an upper bound")
    ap.add_argument("--focus", nargs="*", default=[],
                    help="categories whose images are drawn --focus-weight times as often (weak, confusable ones)")
    ap.add_argument("--focus-weight", type=float, default=3.0)
    ap.add_argument("--init", default=None, help="start from these weights (a previous --out file); if it is "
                    "narrower than --width, it is widened function-preservingly (see widen_from)")
    ap.add_argument("--width", type=int, nargs=3, default=None, metavar=("C1", "C2", "C3"),
                    help="channels at H/2, H/4, H/8 (default: those of --init, else 16 32 48)")
    ap.add_argument("--extra", type=int, default=None, help="extra dilated layers at H/8 (default: --init's, else 0)")
    ap.add_argument("--depth", action="store_true", help="depth weights (4 input channels); default: --init's")
    ap.add_argument("--depth-dropout", type=float, default=0.2,
                    help="with --depth: fraction of FPV images trained without their depth")
    ap.add_argument("--export-only", action="store_true", help="write weights from the checkpoint, no training")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)

    from tools.detection.text import PhraseMatcher, embed
    from training.detector_dataset import vocabulary

    d = _load_many(args.data)
    cats = [str(c) for c in d["categories"]]
    K = len(cats)
    top = ViewData(d["top_images"], d["top_img"], d["top_box"], d["top_cat"], True)
    fpv = ViewData(d["fpv_images"], d["fpv_img"], d["fpv_box"], d["fpv_cat"], False, d.get("fpv_depth"))
    focus = [cats.index(c) for c in args.focus]
    probs = {id(vd): vd.sampling(focus, args.focus_weight) for vd in (top, fpv)}
    batch = {id(top): args.batch, id(fpv): args.fpv_batch or args.batch}
    allpix = np.concatenate([d["top_images"][:500].reshape(-1, 3), d["fpv_images"][:500].reshape(-1, 3)]) / 255.0
    mean = torch.tensor(allpix.mean(0), dtype=torch.float32)
    std = torch.tensor(allpix.std(0) + 1e-3, dtype=torch.float32)
    init = torch.load(args.init, map_location="cpu", weights_only=False) if args.init else None
    init_width = tuple(init["width"]) if init else (16, 32, 48)
    init_extra = int(init.get("extra", 0)) if init else 0
    width = tuple(args.width) if args.width else init_width
    extra = init_extra if args.extra is None else args.extra
    init_depth = bool(init.get("in_depth", False)) if init else False
    in_depth = args.depth or init_depth
    if in_depth and fpv.depth is None:
        raise SystemExit("depth weights need FPV depth: every --data file must have fpv_depth")
    model = CenterDetector(K, width, extra, in_depth)
    init_info = None
    if init is not None:
        if in_depth and not init_depth:
            init["state_dict"] = with_depth_input(init["state_dict"])
            print(f"added a zero-weight depth input to {args.init}")
        if width == init_width and extra == init_extra:
            model.load_state_dict(init["state_dict"])
        else:
            if extra != init_extra:
                raise SystemExit("--init with a different --extra is not supported (only widening)")
            widen_from(model, init["state_dict"], init_width)
            print(f"widened {init_width} -> {width} from {args.init}")
        mean, std = torch.as_tensor(init["mean"]), torch.as_tensor(init["std"])
        init_info = init.get("info")
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=args.lr, total_steps=args.steps, pct_start=0.1)
    budget_s = None if args.minutes is None else 60.0 * args.minutes
    ckpt_path = Path(args.out + ".ckpt")
    step0, history, elapsed0 = 0, [], 0.0
    if ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        model.load_state_dict(ck["model"]); opt.load_state_dict(ck["opt"]); sched.load_state_dict(ck["sched"])
        step0, history = ck["step"], ck["history"]
        elapsed0 = ck.get("elapsed_s", 0.0)
        rng = np.random.default_rng([args.seed, step0])
        print(f"resumed at step {step0}")
    t0 = time.time()
    model.train()
    bar = tqdm(range(step0, step0 if args.export_only else args.steps), desc="train detector", initial=step0, total=args.steps, mininterval=10.0)
    for step in bar:
        elapsed = elapsed0 + time.time() - t0
        if budget_s is not None:
            if elapsed >= budget_s:
                break
            frac = elapsed / budget_s  # 3 % warm-up, then cosine to 2 % of the peak
            lr = args.lr * (frac / 0.03 if frac < 0.03 else 0.02 + 0.49 * (1 + math.cos(math.pi * (frac - 0.03) / 0.97)))
            for g in opt.param_groups:
                g["lr"] = lr
        loss_sum = 0.0
        for vd in (top, fpv):
            idx = rng.choice(len(vd.images), batch[id(vd)], p=probs[id(vd)])
            x, heat_t, ltrb_t, w_t = vd.batch(idx, rng, K, mean, std, with_depth=in_depth,
                                              depth_dropout=args.depth_dropout)
            heat, ltrb = model(x)
            loss = focal_loss(heat, heat_t) + ltrb_loss(ltrb, ltrb_t, w_t)
            loss.backward()
            loss_sum += loss.item()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step(); opt.zero_grad()
        if budget_s is None:
            sched.step()
        history.append(loss_sum)
        if step % 20 == 0:
            bar.set_postfix(loss=f"{np.mean(history[-20:]):.3f}")
        if (step + 1) % args.ckpt_every == 0 or step + 1 == args.steps:
            torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(),
                        "step": step + 1, "history": history, "elapsed_s": elapsed0 + time.time() - t0}, ckpt_path)
    if budget_s is not None:
        torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(),
                    "step": len(history), "history": history, "elapsed_s": elapsed0 + time.time() - t0}, ckpt_path)
    vocab = vocabulary()
    matcher = PhraseMatcher(vocab)
    names = [n for c in vocab for n in dict.fromkeys(matcher.vocabulary[c])]
    ckpt = {"state_dict": model.state_dict(), "categories": cats, "width": list(width), "extra": extra,
            "in_depth": in_depth,
            "mean": mean.numpy(), "std": std.numpy(), "vocabulary": vocab,
            "name_embeddings": embed(names).astype(np.float16).astype(np.float32),
            "info": {"init": init_info, "width": list(width), "extra": extra, "in_depth": in_depth,
                     "depth_dropout": args.depth_dropout if in_depth else None, "focus": args.focus, "lr": args.lr,
                     "steps": len(history), "batch_per_view": batch[id(top)], "fpv_batch": batch[id(fpv)],
                     "train_images": {"top": len(top.images), "fpv": len(fpv.images)},
                     "final_loss": float(np.mean(history[-50:])),
                     "train_seconds_this_run": time.time() - t0}}
    torch.save(ckpt, args.out)
    print(f"saved {args.out}; final loss {np.mean(history[-50:]):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
