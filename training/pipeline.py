"""Training as a pipeline: ``agentic-diffusion train --config F [--resume] [--out DIR]``.

One command from a config file (``training/configs/*.yaml``, validated by ``training.pipeline_config``) to
weights with a manifest:

1. **Data**: builds the seeded dataset the ``data`` section names (``training.planner_dataset.build_split``),
   cached under ``--data-cache`` (default ``data/cache``) by the hash of that section, so a second run (or a
   second rank) reads it instead of rebuilding.
2. **Training**, step by step: the batch of step s, its timesteps, noise, augmentation and withheld obstacles
   depend only on (seed, s) -- never on how many steps ran before in this process -- so ``--resume`` from a
   checkpoint continues the exact curve an uninterrupted run draws. A tqdm bar (rank 0), an EMA of the weights
   (the planner samples with it), gradient clipping, a warm-up / constant / half-cosine learning rate.
3. **Checkpoints** every ``checkpoint.every`` steps and at the end, atomically (written aside, then renamed):
   ``DIR/last.pt`` holds the EMA weights (loadable as planner weights) and the training state (raw weights,
   optimiser, step, RNG states, loss curve, wall time).
4. **Output**: ``DIR/weights.pt`` (EMA, float16, what ``planners.load_planner(weights=...)`` reads) and
   ``DIR/manifest.json`` (config and its hash, data seeds and hash, starting weights, metrics, wall time,
   hardware); with ``output.export`` both are copied there as well (``X.pt`` + ``X.manifest.json``).

**Several processes** (``torchrun --nproc-per-node N -m training.pipeline --config F``, or the console script
under torchrun): each rank gets its share of every global batch (the global batch, and so the loss curve, is
the single-process run's), gradients are averaged by DistributedDataParallel (gloo on CPU, nccl on CUDA), the
logged loss is all-reduced, and only rank 0 builds data, writes checkpoints, weights and the manifest. The
per-step loss matches a single process to float rounding (tested: within 1e-4 relative, 2 CPU ranks).

Without ``--config`` the command is the older epoch-based ``train --planner ...`` of ``training.planner_train``.
"""

from __future__ import annotations

import argparse
import copy
import datetime as dt
import hashlib
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from planners.checkpoint import CHECKPOINT_FORMAT, read_checkpoint
from planners.config import LossWeights, PlannerConfig, SamplingConfig, TrainConfig, get_config
from planners.diffusion.schedule import NoiseSchedule
from planners.diffusion.unet import ConditionalUNet, UNetConfig
from planners.masks import ImageNormalizer, with_occupancy
from training.pipeline_config import ConfigError, TrainingConfig, config_hash, data_hash, load_config

MANIFEST_FORMAT = "agentic-diffusion-manifest/1"
REPO = Path(__file__).resolve().parent.parent
DEFAULT_CACHE = "data/cache"


# ---- processes ----------------------------------------------------------------------------------------
@dataclass
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    backend: str | None = None

    @property
    def main(self) -> bool:
        return self.rank == 0

    def barrier(self) -> None:
        if self.world > 1:
            torch.distributed.barrier()

    def shard(self, n: int) -> np.ndarray:
        """This rank's positions in a global batch of ``n`` (contiguous, as even as possible)."""
        return np.array_split(np.arange(n), self.world)[self.rank]

    def all_sum(self, values: list[float]) -> list[float]:
        if self.world == 1:
            return values
        t = torch.tensor(values, dtype=torch.float64, device=self.device if self.backend == "nccl" else "cpu")
        torch.distributed.all_reduce(t)
        return t.cpu().tolist()


def init_dist() -> Dist:
    """Read torchrun's environment (RANK, WORLD_SIZE, LOCAL_RANK) and start the process group; without it, one
    process on the GPU when there is one, else the CPU."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    cuda = torch.cuda.is_available()
    if world <= 1:
        return Dist(device=torch.device("cuda" if cuda else "cpu"))
    rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    backend = "nccl" if cuda else "gloo"
    if cuda:
        torch.cuda.set_device(local)
    if not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend=backend)
    return Dist(rank, world, local, torch.device(f"cuda:{local}" if cuda else "cpu"), backend)


# ---- data ---------------------------------------------------------------------------------------------
def ensure_data(cfg: TrainingConfig, cache_root: str | Path, dist: Dist, progress: bool = True, log=print):
    """(train split, val split, data record): built once per data section (rank 0), then read from the cache."""
    from training.planner_dataset import build_split, load_split

    spec, key = cfg.build_spec(), data_hash(cfg)
    root = Path(cache_root) / f"{cfg.planner}-{key[:16]}"
    if dist.main and not (root / "data.json").exists():
        tmp = root.with_name(root.name + f".tmp{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        t0 = time.time()
        kw = {"size_px": spec["size_px"]} if cfg.planner == "topview" else {}
        for split in ("train", "val"):
            log(f"building {spec[split]} {cfg.planner} {split} samples (data seed {spec['seed']}) into {root}")
            build_split(cfg.planner, split, spec[split], seed=spec["seed"], out=tmp, progress=progress,
                        map_style_fraction=spec["map_styles"], **kw)
        (tmp / "data.json").write_text(json.dumps({"hash": key, "spec": spec,
                                                   "seconds": round(time.time() - t0, 1)}, indent=1))
        try:
            tmp.rename(root)  # atomic: a cache entry is whole or absent
        except OSError:  # another run built it meanwhile
            shutil.rmtree(tmp, ignore_errors=True)
    dist.barrier()
    train, val = load_split(root, cfg.planner, "train"), load_split(root, cfg.planner, "val")
    from training.planner_dataset import SPLIT_SCENE_SEED

    record = {"hash": key, "cache": str(root), "spec": spec, "n_train": len(train), "n_val": len(val),
              "seeds": {"data_seed": spec["seed"], "train_first_scene_seed": SPLIT_SCENE_SEED["train"],
                        "val_first_scene_seed": SPLIT_SCENE_SEED["val"], "optim_seed": cfg.optim.seed},
              "train_meta": train.meta, "val_meta": val.meta}
    return train, val, record


# ---- the planner this config describes ---------------------------------------------------------------
def planner_config(cfg: TrainingConfig, steps_per_epoch: int) -> PlannerConfig:
    """The ``PlannerConfig`` stored in the weights (its ``train`` part records this run's settings)."""
    m, o = cfg.model, cfg.optim
    base = get_config(cfg.planner)
    return PlannerConfig(
        name=cfg.planner, image_hw=tuple(m.image_hw), unet=UNetConfig.from_dict(m.unet.model_dump()),
        loss=LossWeights(**m.loss.model_dump()),
        train=TrainConfig(epochs=math.ceil(o.steps / steps_per_epoch), batch_size=o.batch_size, lr=o.lr,
                          weight_decay=o.weight_decay, ema_decay=o.ema_decay, augment=o.augment,
                          t_bias_power=o.t_bias_power, anneal_epochs=round(o.anneal_steps / steps_per_epoch),
                          anneal_floor=o.anneal_floor, occupancy_blank=o.occupancy_blank,
                          obstacle_drop=o.obstacle_drop, seed=o.seed),
        sampling=SamplingConfig(**{**base.sampling.__dict__, "T": m.T}),
        endpoint_radius_px=m.endpoint_radius_px, traj_halfwidth_px=m.traj_halfwidth_px,
        occupancy_channel=m.occupancy_channel)


def learning_rate(step: int, o) -> float:
    """Warm-up over ``warmup_steps``, constant, then a half-cosine to ``anneal_floor`` over the last ``anneal_steps``."""
    f = min(1.0, (step + 1) / o.warmup_steps) if o.warmup_steps else 1.0
    start = o.steps - o.anneal_steps
    if o.anneal_steps and step >= start:
        u = min(1.0, (step - start) / o.anneal_steps)
        f *= o.anneal_floor + (1 - o.anneal_floor) * 0.5 * (1 + math.cos(math.pi * u))
    return o.lr * f


def _seed(*parts: int) -> int:
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1, np.uint64)[0] >> 1)


class StepBatches:
    """The global batch of step s and its randomness, a function of (seed, s) alone.

    Epoch e = s // steps_per_epoch visits a permutation seeded by (seed, e) in order; step s's timesteps and
    noise come from a torch generator seeded by (seed, s), its augmentation from a numpy RNG seeded by (seed, s)
    and each sample's withheld obstacles from one seeded by (seed, s, position in the global batch), so any rank
    can draw its share of any step and the union is the single-process batch."""

    def __init__(self, data, pcfg: PlannerConfig, normalizer: ImageNormalizer, o, T: int):
        self.data, self.pcfg, self.normalizer, self.o, self.T = data, pcfg, normalizer, o, T
        self.steps_per_epoch = max(1, len(data) // o.batch_size)  # whole batches only: every step is B samples
        self._perm: tuple[int, np.ndarray] | None = None

    def indices(self, step: int) -> np.ndarray:
        epoch, pos = divmod(step, self.steps_per_epoch)
        if self._perm is None or self._perm[0] != epoch:
            self._perm = (epoch, np.random.default_rng([self.o.seed, 1, epoch]).permutation(len(self.data)))
        b = self.o.batch_size
        return np.sort(self._perm[1][pos * b:(pos + 1) * b])

    def shard(self, step: int, positions: np.ndarray):
        """(image, x0, t, noise) for ``positions`` of step ``step``'s global batch (CPU tensors)."""
        from training.planner_train import augment, withhold_obstacles

        o, pcfg, b = self.o, self.pcfg, self.o.batch_size
        idx = self.indices(step)[positions]
        g = torch.Generator().manual_seed(_seed(o.seed, 2, step))
        t_all = (self.T * torch.rand(b, generator=g, dtype=torch.float64) ** (1.0 / o.t_bias_power)).long()
        t_all = t_all.clamp_(0, self.T - 1)
        noise_all = torch.randn((b, 3, *pcfg.image_hw), generator=g)
        x = self.data.image_input(idx)
        if pcfg.occupancy_channel:
            occ = self.data.occupancy[idx]
            occ = np.stack([withhold_obstacles(occ[k:k + 1], pcfg.train,
                                               np.random.default_rng([o.seed, 4, step, int(j)]))[0]
                            for k, j in enumerate(positions)])
            x = with_occupancy(x, occ)
        image, x0 = augment(self.normalizer(x), self.data.x0(idx, pcfg), o.augment,
                            np.random.default_rng([o.seed, 3, step]))
        return image, x0, t_all[positions], noise_all[positions]


@torch.no_grad()
def validation_loss(model, schedule: NoiseSchedule, data, normalizer, pcfg: PlannerConfig, device,
                    batch_size: int = 64, seed: int = 1234) -> dict[str, float]:
    """Mean loss over the split with fixed seeded timesteps and noise (as ``planner_train.validation_loss``)."""
    from training.planner_train import (
        condition_input,
        masked_channel_losses,
        noisy_input,
        planner_loss,
        sample_timesteps,
    )

    was = model.training
    model.eval()
    g = torch.Generator().manual_seed(seed)
    totals, n = {"loss": 0.0, "start": 0.0, "goal": 0.0, "traj": 0.0}, 0
    for lo in range(0, len(data), batch_size):
        idx = np.arange(lo, min(lo + batch_size, len(data)))
        image, x0 = normalizer(condition_input(data, idx, pcfg)), data.x0(idx, pcfg)
        t = sample_timesteps(len(idx), schedule.T, 1.0, g)
        noise = torch.randn(x0.shape, generator=g)
        x0, image, t, noise = x0.to(device), image.to(device), t.to(device), noise.to(device)
        parts = masked_channel_losses(model(noisy_input(schedule, x0, t, noise), t, image), x0)
        totals["loss"] += float(planner_loss(parts, pcfg.loss)) * len(idx)
        for k, v in parts.items():
            totals[k] += float(v) * len(idx)
        n += len(idx)
    model.train(was)
    return {k: v / max(n, 1) for k, v in totals.items()}


@torch.no_grad()
def _ema_update(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    for pe, pm in zip(ema.parameters(), model.parameters()):
        pe.mul_(decay).add_(pm.detach(), alpha=1 - decay)
    for be, bm in zip(ema.buffers(), model.buffers()):
        be.copy_(bm)


def _cpu(sd: dict) -> dict:
    return {k: v.detach().cpu() for k, v in sd.items()}


def _atomic_save(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)  # never a half-written file under the real name


def _atomic_text(text: str, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def hardware(dist: Dist) -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cuda = torch.cuda.is_available()
    return {"cpu": cpu, "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
            "device": str(dist.device),
            "gpu": [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())] if cuda else [],
            "torch": torch.__version__, "cuda": torch.version.cuda if cuda else None,
            "python": platform.python_version(), "platform": platform.platform(),
            "world_size": dist.world, "backend": dist.backend}


def _git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], check=False, capture_output=True, text=True,
                             timeout=10)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _display_path(p: str | Path) -> str:
    p = Path(p).resolve()
    try:
        return str(p.relative_to(REPO))
    except ValueError:
        return str(p)


def curve_summary(losses: list[float], points: int = 50) -> dict:
    a = np.asarray(losses, float)
    if not len(a):
        return {}
    tail = a[-max(1, len(a) // 10):]
    every = max(1, math.ceil(len(a) / points))
    return {"steps": len(a), "first": float(a[0]), "last": float(a[-1]), "min": float(a.min()),
            "min_step": int(a.argmin()) + 1, "mean_first_10pct": float(a[:max(1, len(a) // 10)].mean()),
            "mean_last_10pct": float(tail.mean()),
            "every": every, "points": [[int(i) + 1, float(a[i])] for i in range(0, len(a), every)]}


# ---- the run ------------------------------------------------------------------------------------------
def train_pipeline(cfg: TrainingConfig, *, config_path: str | Path | None = None, out: str | Path | None = None,
                   resume: bool = False, until: int | None = None, cache: str | Path = DEFAULT_CACHE,
                   export: bool = True, progress: bool = True, threads: int | None = None, log=print) -> dict:
    """Run ``cfg`` (see the module doc). ``until``: stop after that step (checkpointed), as an interrupted run
    would. Returns {"run_dir", "step", "loss_curve", "manifest" (None unless the run finished)}."""
    from torch.nn.parallel import DistributedDataParallel

    from training.planner_train import init_from_checkpoint, masked_channel_losses, noisy_input, planner_loss

    dist = init_dist()
    if threads:
        torch.set_num_threads(threads)
    if not dist.main:
        log = lambda *_a, **_k: None
    o = cfg.optim
    run_dir = Path(out or cfg.output.dir)
    if o.batch_size < dist.world:
        raise ConfigError(f"optim.batch_size ({o.batch_size}) is smaller than the number of processes ({dist.world})")
    if dist.main:
        run_dir.mkdir(parents=True, exist_ok=True)
    chash = config_hash(cfg)
    train_data, val_data, data_rec = ensure_data(cfg, cache, dist, progress=progress and dist.main, log=log)
    spe = max(1, len(train_data) // o.batch_size)
    pcfg = planner_config(cfg, spe)

    torch.manual_seed(o.seed)
    from training.planner_train import condition_input

    normalizer = ImageNormalizer.fit(condition_input(train_data, np.arange(min(len(train_data), 2000)), pcfg))
    model = ConditionalUNet(pcfg.unet)
    init_rec = None
    if cfg.init_from:
        normalizer = init_from_checkpoint(model, normalizer, cfg.init_from)
        init_rec = {"path": _display_path(cfg.init_from), "sha256": file_sha256(cfg.init_from),
                    "info": read_checkpoint(cfg.init_from).get("info", {})}
        log(f"starting from the weights of {cfg.init_from}")
    model.to(dist.device)
    ema = copy.deepcopy(model).eval()
    opt = torch.optim.AdamW(model.parameters(), lr=o.lr, weight_decay=o.weight_decay)
    schedule = NoiseSchedule(pcfg.sampling.T)
    batches = StepBatches(train_data, pcfg, normalizer, o, pcfg.sampling.T)

    step, losses, lrs, elapsed0, vals, runs = 0, [], [], 0.0, [], []
    last = run_dir / "last.pt"
    if resume and last.exists():
        ck = torch.load(last, map_location="cpu", weights_only=False)
        st = ck["train_state"]
        if st["config_hash"] != chash:
            raise ConfigError(f"{last} was written by another config (hash {st['config_hash'][:12]}, this one "
                              f"{chash[:12]}); resume with the same config or use a new --out")
        model.load_state_dict(st["model"])
        ema.load_state_dict(ck["model"])
        opt.load_state_dict(st["optimizer"])
        torch.set_rng_state(st["torch_rng"])
        if dist.device.type == "cuda" and st.get("cuda_rng") is not None:
            torch.cuda.set_rng_state(st["cuda_rng"])
        step, losses, lrs = st["step"], list(st["loss_curve"]), list(st["lr_curve"])
        elapsed0, vals, runs = st["elapsed_s"], list(st["val"]), list(st["runs"])
        log(f"resumed from {last} at step {step}")
    elif resume:
        log(f"nothing to resume in {run_dir}: starting at step 0")
    elif last.exists():
        raise ConfigError(f"{run_dir} already holds a run (last.pt); pass --resume to continue it or --out for a new one")

    net = model
    if dist.world > 1:
        net = DistributedDataParallel(model, device_ids=[dist.local_rank] if dist.device.type == "cuda" else None)
    model.train()
    end = o.steps if until is None else min(o.steps, until)
    log(f"{cfg.planner}: {model.num_parameters() / 1e6:.3f} M parameters, {len(train_data)} train / {len(val_data)} "
        f"val samples, global batch {o.batch_size} over {dist.world} process(es) on {dist.device}, "
        f"steps {step} -> {end} of {o.steps}")
    runs.append({"from_step": step, "world_size": dist.world, "device": str(dist.device),
                 "started": dt.datetime.now(dt.UTC).isoformat(timespec="seconds")})
    t0 = time.time()
    mine = dist.shard(o.batch_size)
    weight = len(mine) * dist.world / o.batch_size  # so DDP's gradient mean is the global batch mean

    def save(final_step: int) -> None:
        if not dist.main:
            return
        val = validation_loss(ema, schedule, val_data, normalizer, pcfg, dist.device)
        if not vals or vals[-1]["step"] != final_step:
            vals.append({"step": final_step, **val})
        state = {"model": _cpu(model.state_dict()), "optimizer": opt.state_dict(), "step": final_step,
                 "torch_rng": torch.get_rng_state(),
                 "cuda_rng": torch.cuda.get_rng_state() if dist.device.type == "cuda" else None,
                 "loss_curve": losses, "lr_curve": lrs, "val": vals, "runs": runs,
                 "elapsed_s": elapsed0 + time.time() - t0, "config_hash": chash, "config": cfg.canonical()}
        info = {"step": final_step, "val_loss": val["loss"], "config_hash": chash, "n_train": len(train_data),
                "dataset": data_rec["spec"]}
        _atomic_save({"format": CHECKPOINT_FORMAT, "config": pcfg.to_dict(), "normalizer": normalizer.state_dict(),
                      "model": _cpu(ema.state_dict()), "info": info, "train_state": state}, last)
        _atomic_text(json.dumps({"loss": losses, "lr": lrs, "val": vals}), run_dir / "loss_curve.json")

    bar = tqdm(range(step, end), desc=f"train {cfg.planner}", initial=step, total=o.steps, disable=not (
        progress and dist.main), mininterval=2.0, dynamic_ncols=True)
    for s in bar:
        image, x0, t, noise = batches.shard(s, mine)
        image, x0, t, noise = (v.to(dist.device) for v in (image, x0, t, noise))
        parts = masked_channel_losses(net(noisy_input(schedule, x0, t, noise), t, image), x0)
        loss = planner_loss(parts, pcfg.loss)
        lr = learning_rate(s, o)
        for group in opt.param_groups:
            group["lr"] = lr
        opt.zero_grad(set_to_none=True)
        (loss * weight if weight != 1.0 else loss).backward()
        if o.grad_clip:
            torch.nn.utils.clip_grad_norm_(model.parameters(), o.grad_clip)
        opt.step()
        _ema_update(ema, model, min(o.ema_decay, (2 + s) / (11 + s)))
        lv = dist.all_sum([float(loss.detach()) * len(mine)])[0] / o.batch_size
        losses.append(lv)
        lrs.append(lr)
        bar.set_postfix(loss=f"{lv:.4f}", refresh=False)
        if (s + 1) % cfg.checkpoint.every == 0 or s + 1 == end:
            save(s + 1)
    bar.close()
    result = {"run_dir": str(run_dir), "step": end, "loss_curve": losses, "manifest": None}
    if end < o.steps or not dist.main:
        dist.barrier()
        return result

    ck = torch.load(last, map_location="cpu", weights_only=False)
    st = ck["train_state"]
    wall = st["elapsed_s"]
    weights = run_dir / "weights.pt"
    slim_info = dict(ck["info"], config_hash=chash, manifest="manifest.json")
    _atomic_save({"format": CHECKPOINT_FORMAT, "config": ck["config"], "normalizer": ck["normalizer"],
                  "model": {k: (v.half() if v.is_floating_point() else v) for k, v in ck["model"].items()},
                  "info": slim_info}, weights)
    shown = _display_path(config_path) if config_path else None
    manifest = {
        "format": MANIFEST_FORMAT, "model": cfg.planner, "kind": "planner",
        "weights": {"file": weights.name, "sha256": file_sha256(weights), "dtype": "float16 (EMA weights)"},
        "config_file": shown, "config_hash": chash, "config": cfg.canonical(),
        "command": f"agentic-diffusion train --config {shown or '<config>'}",
        "argv": sys.argv,
        "data": {k: data_rec[k] for k in ("hash", "spec", "seeds", "n_train", "n_val", "cache")},
        "init_from": init_rec,
        "metrics": {"final_loss": losses[-1], "final_loss_mean_last_10pct": curve_summary(losses)["mean_last_10pct"],
                    "val_loss_ema": st["val"][-1]["loss"] if st["val"] else None, "val": st["val"],
                    "loss_curve": curve_summary(losses)},
        "steps": o.steps, "global_batch": o.batch_size, "wall_time_s": round(wall, 2), "runs": st["runs"],
        "hardware": hardware(dist), "git_commit": _git_commit(),
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
    }
    _atomic_text(json.dumps(manifest, indent=1), run_dir / "manifest.json")
    if export and cfg.output.export:
        dst = Path(cfg.output.export)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(weights, dst)
        _atomic_text(json.dumps(dict(manifest, weights=dict(manifest["weights"], file=dst.name)), indent=1),
                     dst.with_name(dst.stem + ".manifest.json"))
        log(f"exported {dst} (+ {dst.stem}.manifest.json)")
    log(f"done: {o.steps} steps, final loss {losses[-1]:.4f}, EMA val loss {manifest['metrics']['val_loss_ema']:.4f}, "
        f"{wall:.0f} s; {weights} + manifest.json")
    result["manifest"] = manifest
    dist.barrier()
    return result


# ---- CLI ----------------------------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    from training.planner_train import add_arguments as legacy_arguments

    p.add_argument("--config", default=None, metavar="F",
                   help="a training config (training/configs/*.yaml, or its bare name): build the data, train, "
                        "write weights + manifest. Without it: the epoch-based --planner run below")
    p.add_argument("--resume", action="store_true", help="with --config: continue from OUT/last.pt")
    p.add_argument("--until", type=int, default=None, metavar="STEP",
                   help="with --config: stop after this step (checkpointed; --resume continues)")
    p.add_argument("--data-cache", default=DEFAULT_CACHE, metavar="DIR",
                   help=f"with --config: where built datasets are cached by data hash (default {DEFAULT_CACHE})")
    p.add_argument("--no-export", action="store_true", help="with --config: do not copy to output.export")
    legacy_arguments(p)  # --planner, --data, --out, --epochs, ..., --threads, --no-progress


_LEGACY_ONLY = ("planner", "epochs", "batch_size", "lr", "limit", "init_from")


def run(args: argparse.Namespace) -> int:
    if args.config is None:
        from training.planner_train import run as legacy_run

        if args.planner is None:
            args.planner = "topview"
        return legacy_run(args)
    clash = [k for k in _LEGACY_ONLY if getattr(args, k, None) not in (None, False)]
    clash += [k for k in ("export", "no_resume") if getattr(args, k)]
    if clash:
        print(f"error: --{', --'.join(c.replace('_', '-') for c in clash)} belong to the --planner run; with --config "
              "the config file says it (edit a copy)", file=sys.stderr)
        return 2
    try:
        cfg = load_config(args.config)
        train_pipeline(cfg, config_path=_resolve(args.config), out=args.out, resume=args.resume, until=args.until,
                       cache=args.data_cache, export=not args.no_export, progress=not args.no_progress,
                       threads=args.threads)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()
    return 0


def _resolve(path: str) -> Path:
    p = Path(path)
    if not p.exists() and not p.suffix:
        from training.pipeline_config import CONFIG_DIR

        p = CONFIG_DIR / f"{path}.yaml"
    return p


def main(argv: list[str] | None = None) -> int:
    """``python -m training.pipeline ...`` (what torchrun launches): the same as ``agentic-diffusion train``."""
    p = argparse.ArgumentParser(prog="agentic-diffusion train", description="train a model from a config")
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
