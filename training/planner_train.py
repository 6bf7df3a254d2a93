"""One config-driven training loop for both planners (``agentic-diffusion train --planner topview|fpv``).

Per epoch: a tqdm bar over shuffled batches, the validation loss (fixed seeded timesteps and noise, so epochs
compare), a checkpoint ``last.pt`` (+ ``best.pt`` on a new best validation loss) holding the EMA weights the
planner samples with, the raw weights, optimiser, EMA and RNG state; ``--resume`` (the default) continues from
``last.pt``. ``--export`` copies the best EMA weights, slimmed to float16, to ``planners/weights/<planner>.pt``.

The loss is the paper's: ``lambda_path * w_t * MSE(traj) + lambda_endpoint * 1/2 (w_s MSE(start) + w_g MSE(goal))``
on the network's prediction of the clean masks x0. The start/goal channels of x_t are kept clean during
training, exactly as the sampler inpaints them at every reverse step ("the forward process ... preserving the
start and goal conditioning information").
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage
from tqdm import tqdm

from planners.checkpoint import CHECKPOINT_FORMAT, read_checkpoint, weights_path
from planners.config import LossWeights, PlannerConfig, get_config
from planners.diffusion.schedule import NoiseSchedule
from planners.diffusion.unet import ConditionalUNet
from planners.masks import GOAL, START, TRAJ, ImageNormalizer, with_occupancy


# ---- loss ----------------------------------------------------------------------------------------------
def masked_channel_losses(pred: torch.Tensor, x0: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-channel MSE over B x H x W (the paper's 1/N sums)."""
    se = (pred - x0) ** 2
    return {"start": se[:, START].mean(), "goal": se[:, GOAL].mean(), "traj": se[:, TRAJ].mean()}


def planner_loss(parts: dict[str, torch.Tensor], w: LossWeights) -> torch.Tensor:
    path = w.w_t * parts["traj"]
    endpoint = 0.5 * (w.w_s * parts["start"] + w.w_g * parts["goal"])
    return w.lambda_path * path + w.lambda_endpoint * endpoint


def noisy_input(schedule: NoiseSchedule, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """Forward-noise the masks, keeping the start/goal channels clean (they are inpainted when sampling)."""
    x_t = schedule.add_noise(x0, noise, t)
    x_t[:, :TRAJ] = x0[:, :TRAJ]
    return x_t


def sample_timesteps(b: int, T: int, bias_power: float = 1.0, generator: torch.Generator | None = None) -> torch.Tensor:
    """(b,) long in [0, T): t = floor(T * u^(1/bias_power)); bias_power = 1 is uniform."""
    u = torch.rand(b, generator=generator, dtype=torch.float64)
    return (T * u ** (1.0 / bias_power)).long().clamp_(0, T - 1)


def compute_loss(model: ConditionalUNet, schedule: NoiseSchedule, image: torch.Tensor, x0: torch.Tensor,
                 weights: LossWeights, generator: torch.Generator | None = None,
                 t_bias_power: float = 1.0) -> tuple[torch.Tensor, dict]:
    """image: (B, C, H, W) normalised; x0: (B, 3, H, W) in [-1, 1] -> (scalar loss, per-channel parts)."""
    b = x0.shape[0]
    t = sample_timesteps(b, schedule.T, t_bias_power, generator)
    noise = torch.randn(x0.shape, generator=generator)
    pred = model(noisy_input(schedule, x0, t, noise), t, image)
    parts = masked_channel_losses(pred, x0)
    return planner_loss(parts, weights), {k: float(v.detach()) for k, v in parts.items()}


def lr_factor(step: int, epoch_pos: float, warmup: int, tc) -> float:
    """Warm-up over the first ``warmup`` steps, a constant rate, then a half-cosine anneal over the last
    ``tc.anneal_epochs`` epochs. ``epoch_pos`` = epochs done + fraction of the current one: the anneal follows
    the configured epoch count (extend a run with ``--epochs`` and it moves to the new end) and does not depend
    on the dataset size, which may change between resumes."""
    f = min(1.0, (step + 1) / warmup)
    start = max(0, tc.epochs - tc.anneal_epochs)
    if tc.anneal_epochs > 0 and epoch_pos >= start:
        u = min(1.0, (epoch_pos - start) / tc.anneal_epochs)
        f *= tc.anneal_floor + (1 - tc.anneal_floor) * 0.5 * (1 + math.cos(math.pi * u))
    return f


# ---- the condition ----------------------------------------------------------------------------------------
def withhold_obstacles(occupancy: np.ndarray, tc, rng: np.random.Generator) -> np.ndarray:
    """(B, H, W) bool obstacle maps -> copies with the map withheld wholly in ``tc.occupancy_blank`` of the
    samples and obstacle by obstacle (each connected one with probability 1/2) in ``tc.obstacle_drop`` of them:
    the label paths still avoid what was withheld, so the network must keep reading it from the pixels."""
    out = occupancy.copy()
    for i, u in enumerate(rng.random(len(out))):
        if u < tc.occupancy_blank:
            out[i] = False
        elif u < tc.occupancy_blank + tc.obstacle_drop:
            labels, n = ndimage.label(out[i])
            out[i][np.isin(labels, 1 + np.flatnonzero(rng.random(n) < 0.5))] = False
    return out


def condition_input(data, idx, cfg: PlannerConfig, rng: np.random.Generator | None = None) -> np.ndarray:
    """(B, H, W, C) what the network is conditioned on: the image (RGB [+ depth]) [+ the known-obstacle map when
    ``cfg.occupancy_channel``; with ``rng`` (training) partly withheld, see ``withhold_obstacles``]."""
    x = data.image_input(idx)
    if not cfg.occupancy_channel:
        return x
    occ = data.occupancy[idx]
    return with_occupancy(x, occ if rng is None else withhold_obstacles(occ, cfg.train, rng))


# ---- augmentation ----------------------------------------------------------------------------------------
def augment(image: torch.Tensor, x0: torch.Tensor, mode: str, rng: np.random.Generator):
    """The same random symmetry applied to image and masks. Top view: the 8 dihedral symmetries of a map (a
    rotated or mirrored floor plan is still a floor plan); FPV: left-right mirror only."""
    if mode == "none":
        return image, x0
    if mode == "hflip":
        if rng.random() < 0.5:
            return image.flip(-1), x0.flip(-1)
        return image, x0
    if mode != "dihedral":
        raise ValueError(f"unknown augmentation {mode!r}; use dihedral | hflip | none")
    k = int(rng.integers(4))
    if k:
        image, x0 = torch.rot90(image, k, (-2, -1)), torch.rot90(x0, k, (-2, -1))
    if rng.random() < 0.5:
        image, x0 = image.flip(-1), x0.flip(-1)
    return image, x0


# ---- checkpoints -----------------------------------------------------------------------------------------
def save_checkpoint(path: Path, cfg: PlannerConfig, normalizer: ImageNormalizer, ema: ConditionalUNet,
                    train_state: dict | None, info: dict) -> None:
    ckpt = {"format": CHECKPOINT_FORMAT, "config": cfg.to_dict(), "normalizer": normalizer.state_dict(),
            "model": ema.state_dict(), "info": info}
    if train_state is not None:
        ckpt["train_state"] = train_state
    tmp = path.with_suffix(".tmp")
    torch.save(ckpt, tmp)
    tmp.replace(path)  # never leave a half-written checkpoint behind


def export_weights(src: Path, dst: Path) -> Path:
    """Slim a training checkpoint to what inference needs: config, normaliser, EMA weights in float16."""
    ckpt = torch.load(src, map_location="cpu", weights_only=False)
    slim = {k: ckpt[k] for k in ("format", "config", "normalizer", "info")}
    slim["model"] = {k: (v.half() if v.is_floating_point() else v) for k, v in ckpt["model"].items()}
    slim["info"] = dict(slim["info"], exported_from=str(src))
    dst.parent.mkdir(parents=True, exist_ok=True)
    torch.save(slim, dst)
    return dst


def _model_part(d: dict) -> dict:
    """What a resumed run must share with its checkpoint: everything but the training hyper-parameters
    (epochs, learning rate, timestep sampling ... may change; they are logged in the history) and the
    inference-time sampling defaults (steps, candidates: they do not touch the weights)."""
    return {k: v for k, v in d.items() if k not in ("train", "sampling")}


def init_from_checkpoint(model: ConditionalUNet, normalizer: ImageNormalizer, path: str | Path
                         ) -> ImageNormalizer:
    """Start a new run from another checkpoint's EMA weights (e.g. to add a conditioning channel): tensors of the
    same shape are copied; the encoder's input layer, when it has more input channels here, gets the old
    channels' weights and zeros for the new ones, so the network starts out computing exactly what the old one
    did. Returns the normaliser: the old channels' statistics, ``normalizer``'s for the new ones."""
    ck = read_checkpoint(path)
    old, own = {k: v.float() for k, v in ck["model"].items()}, model.state_dict()
    for k, v in own.items():
        w = old.get(k)
        if w is not None and w.shape == v.shape:
            own[k] = w
        elif k == "encoder.stem.weight" and w is not None and w.shape[1] < v.shape[1] \
                and (w.shape[0], *w.shape[2:]) == (v.shape[0], *v.shape[2:]):
            own[k] = torch.cat([w, torch.zeros_like(v[:, w.shape[1]:])], 1)  # pixel-unshuffle: channel-major
        else:
            raise ValueError(f"cannot start from {path}: its {k} is {None if w is None else tuple(w.shape)}, "
                             f"this model's is {tuple(v.shape)}")
    model.load_state_dict(own)
    n_old, new = len(ck["normalizer"]["mean"]), normalizer.state_dict()
    return ImageNormalizer(ck["normalizer"]["mean"] + new["mean"][n_old:], ck["normalizer"]["std"] + new["std"][n_old:])


# ---- the loop --------------------------------------------------------------------------------------------
@torch.no_grad()
def _ema_update(ema: ConditionalUNet, model: ConditionalUNet, decay: float) -> None:
    for pe, pm in zip(ema.parameters(), model.parameters()):
        pe.mul_(decay).add_(pm.detach(), alpha=1 - decay)
    for be, bm in zip(ema.buffers(), model.buffers()):
        be.copy_(bm)


@torch.no_grad()
def validation_loss(model: ConditionalUNet, schedule: NoiseSchedule, data, normalizer: ImageNormalizer,
                    cfg: PlannerConfig, batch_size: int = 64, seed: int = 1234) -> dict[str, float]:
    """Mean loss over the whole split with fixed timesteps and noise (seeded), so epochs compare."""
    model.eval()
    g = torch.Generator().manual_seed(seed)
    totals, n = {"loss": 0.0, "start": 0.0, "goal": 0.0, "traj": 0.0}, 0
    for lo in range(0, len(data), batch_size):
        idx = np.arange(lo, min(lo + batch_size, len(data)))
        image, x0 = normalizer(condition_input(data, idx, cfg)), data.x0(idx, cfg)
        loss, parts = compute_loss(model, schedule, image, x0, cfg.loss, generator=g)
        totals["loss"] += float(loss) * len(idx)
        for k, v in parts.items():
            totals[k] += v * len(idx)
        n += len(idx)
    return {k: v / max(n, 1) for k, v in totals.items()}


def train(cfg: PlannerConfig, train_data, val_data, out_dir: str | Path, *, resume: bool = True,
          export_to: str | Path | None = None, init_from: str | Path | None = None, progress: bool = True,
          log=print) -> dict:
    """Train (or resume) and return the history {'epochs': [...], 'best_val': float}. ``init_from``: a
    checkpoint to start a new run from (``init_from_checkpoint``; ignored when resuming)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tc = cfg.train
    torch.manual_seed(tc.seed)
    schedule = NoiseSchedule(cfg.sampling.T)
    normalizer = ImageNormalizer.fit(condition_input(train_data, np.arange(min(len(train_data), 2000)), cfg))
    model = ConditionalUNet(cfg.unet)
    ema = copy.deepcopy(model).eval()
    opt = torch.optim.AdamW(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    steps_per_epoch = math.ceil(len(train_data) / tc.batch_size)
    total_steps = steps_per_epoch * tc.epochs
    warmup = min(200, total_steps // 10 + 1)
    rng = np.random.default_rng(tc.seed)
    history: dict = {"epochs": [], "best_val": float("inf")}
    start_epoch, step = 0, 0

    last = out_dir / "last.pt"
    if init_from is not None and not (resume and last.exists()):
        normalizer = init_from_checkpoint(model, normalizer, init_from)
        ema = copy.deepcopy(model).eval()
        history["init_from"] = str(init_from)
        log(f"starting from the weights of {init_from}")
    if resume and last.exists():
        ck = torch.load(last, map_location="cpu", weights_only=False)
        if _model_part(ck["config"]) != _model_part(cfg.to_dict()):
            raise ValueError(f"{last} was trained with a different model/data config; use a new --out or --no-resume")
        changed = {k: (ck["config"]["train"].get(k), v) for k, v in cfg.to_dict()["train"].items()
                   if ck["config"]["train"].get(k) != v}
        st = ck["train_state"]
        model.load_state_dict(st["model"])
        ema.load_state_dict(ck["model"])
        opt.load_state_dict(st["optimizer"])
        rng.bit_generator.state = st["np_rng"]
        torch.set_rng_state(st["torch_rng"])
        normalizer = ImageNormalizer.from_state_dict(ck["normalizer"])
        history, start_epoch, step = st["history"], st["epoch"], st["step"]
        if changed:
            history.setdefault("config_changes", []).append({"at_epoch": start_epoch, "train": changed})
        log(f"resumed from {last} at epoch {start_epoch} (best val {history['best_val']:.4f})"
            + (f"; training settings changed: {changed}" if changed else ""))
    log(f"{cfg.name}: {model.num_parameters() / 1e6:.2f} M parameters, {len(train_data)} train / "
        f"{len(val_data)} val samples, {steps_per_epoch} steps per epoch, {tc.epochs} epochs")

    for epoch in range(start_epoch, tc.epochs):
        model.train()
        t0 = time.time()
        perm = rng.permutation(len(train_data))
        run_loss = 0.0
        bar = tqdm(range(steps_per_epoch), desc=f"{cfg.name} epoch {epoch + 1}/{tc.epochs}", disable=not progress,
                   mininterval=5.0, dynamic_ncols=True)
        for i in bar:
            idx = np.sort(perm[i * tc.batch_size:(i + 1) * tc.batch_size])
            image, x0 = augment(normalizer(condition_input(train_data, idx, cfg, rng)), train_data.x0(idx, cfg),
                                tc.augment, rng)
            loss, _ = compute_loss(model, schedule, image, x0, cfg.loss, t_bias_power=tc.t_bias_power)
            lr = tc.lr * lr_factor(step, epoch + i / steps_per_epoch, warmup, tc)
            for group in opt.param_groups:
                group["lr"] = lr
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            step += 1
            _ema_update(ema, model, min(tc.ema_decay, (1 + step) / (10 + step)))
            lv = loss.item()
            run_loss = 0.98 * run_loss + 0.02 * lv if i else lv
            bar.set_postfix(loss=f"{run_loss:.4f}")
        val = validation_loss(ema, schedule, val_data, normalizer, cfg)
        rec = {"epoch": epoch + 1, "train_loss": run_loss, "val": val, "seconds": time.time() - t0,
               "lr": lr}
        history["epochs"].append(rec)
        best = val["loss"] < history["best_val"]
        if best:
            history["best_val"] = val["loss"]
        info = {"epoch": epoch + 1, "val_loss": val["loss"], "n_train": len(train_data),
                "dataset": getattr(train_data, "meta", {})}
        train_state = {"model": model.state_dict(), "optimizer": opt.state_dict(),
                       "np_rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                       "history": history, "epoch": epoch + 1, "step": step}
        save_checkpoint(last, cfg, normalizer, ema, train_state, info)
        if best:
            save_checkpoint(out_dir / "best.pt", cfg, normalizer, ema, None, info)
            if export_to is not None:
                export_weights(out_dir / "best.pt", Path(export_to))
        (out_dir / "history.json").write_text(json.dumps(history, indent=1))
        log(f"epoch {epoch + 1}/{tc.epochs}: train {run_loss:.4f}  val {val['loss']:.4f} (traj {val['traj']:.4f}, "
            f"start {val['start']:.5f}, goal {val['goal']:.5f})  {rec['seconds']:.0f} s{'  *best' if best else ''}")
    return history


# ---- CLI -------------------------------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--planner", choices=["topview", "fpv"], default=None, help="default topview")
    p.add_argument("--data", default="data", help="dataset root (from `dataset build`), default ./data")
    p.add_argument("--out", default=None, help="run dir; with --config default the config's output.dir, "
                                              "else DATA/runs/PLANNER")
    p.add_argument("--epochs", type=int, default=None, help="override the config's epoch count")
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--limit", type=int, default=None, help="use only the first N training samples (smoke runs)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (the machine is shared)")
    p.add_argument("--no-resume", action="store_true", help="start over even if OUT/last.pt exists")
    p.add_argument("--init-from", default=None, metavar="CKPT",
                   help="start a new run from this checkpoint's weights (new input channels start at zero)")
    p.add_argument("--export", action="store_true",
                   help="after each new best epoch, write slim weights to planners/weights/PLANNER.pt")
    p.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from training.planner_dataset import DatasetError, load_split

    torch.set_num_threads(max(1, args.threads))
    args.planner = args.planner or "topview"
    cfg = get_config(args.planner)
    tc = cfg.train
    overrides = {k: v for k, v in (("epochs", args.epochs), ("batch_size", args.batch_size), ("lr", args.lr))
                 if v is not None}
    if overrides:
        cfg = cfg.replace(train=replace(tc, **overrides))
    try:
        tr = load_split(args.data, args.planner, "train", limit=args.limit)
        va = load_split(args.data, args.planner, "val", limit=None if args.limit is None else max(64, args.limit // 5))
    except DatasetError as e:
        print(f"error: {e}")
        return 2
    out = Path(args.out) if args.out else Path(args.data) / "runs" / args.planner
    export_to = weights_path(args.planner) if args.export else None
    hist = train(cfg, tr, va, out, resume=not args.no_resume, export_to=export_to, init_from=args.init_from,
                 progress=not args.no_progress)
    print(f"done: best val loss {hist['best_val']:.4f}; checkpoints in {out}"
          + (f"; weights exported to {export_to}" if export_to else ""))
    return 0
