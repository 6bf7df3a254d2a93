"""Loading planner weights: a checkpoint file -> the network, its config and normaliser -> a ready planner.

A checkpoint is a plain dict (``format``, ``config``, ``normalizer``, ``model`` state dict, ``info``) of tensors,
numbers and strings only, so loading it never depends on where the code that wrote it lived. The training
package writes these files (``training.planner_train``); this module only reads them.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch

from planners.config import FPV, TOPVIEW, PlannerConfig
from planners.diffusion.unet import ConditionalUNet
from planners.fpv import FPVPlanner
from planners.masks import ImageNormalizer
from planners.planner import DiffusionPlanner
from planners.topview import TopViewPlanner

CHECKPOINT_FORMAT = "agentic-diffusion-planner/1"
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
PLANNERS = ("topview", "fpv")
_CLASSES: dict[str, type[DiffusionPlanner]] = {"topview": TopViewPlanner, "fpv": FPVPlanner}
_SAMPLING_POLICY = {"topview": TOPVIEW.sampling, "fpv": FPV.sampling}


def weights_path(name: str) -> Path:
    """Where the committed weights of planner ``name`` live."""
    return WEIGHTS_DIR / f"{name}.pt"


def read_checkpoint(path: str | Path) -> dict:
    """The checkpoint dict at ``path``, after checking that it is a planner checkpoint."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no planner weights at {path}; train with `agentic-diffusion train --planner ...`"
                                " --export, or pass the path of a checkpoint")
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    if ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a planner checkpoint (format {ckpt.get('format')!r}, "
                         f"expected {CHECKPOINT_FORMAT!r})")
    return ckpt


def load_model(path: str | Path) -> tuple[ConditionalUNet, PlannerConfig, ImageNormalizer, dict]:
    """Rebuild (EMA model in eval mode, config, normaliser, info) from a checkpoint or exported weights: the
    arguments of ``DiffusionPlanner(...)``."""
    ckpt = read_checkpoint(path)
    cfg = PlannerConfig.from_dict(ckpt["config"])
    model = ConditionalUNet(cfg.unet)
    model.load_state_dict({k: v.float() for k, v in ckpt["model"].items()})
    model.eval()
    return model, cfg, ImageNormalizer.from_state_dict(ckpt["normalizer"]), ckpt.get("info", {})


def load_planner(name: str, weights: str | Path | None = None) -> DiffusionPlanner:
    """'topview' -> TopViewPlanner, 'fpv' -> FPVPlanner, from committed weights (or a checkpoint path). It
    samples as ``planners.config.TOPVIEW`` / ``FPV`` say today: sampling is inference policy, not part of the
    weights (the checkpoint's copy records what its training run used); only T is the checkpoint's."""
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; choose one of {PLANNERS}")
    planner = _CLASSES[name](*load_model(Path(weights) if weights is not None else weights_path(name)))
    policy = replace(_SAMPLING_POLICY[name], T=planner.cfg.sampling.T)
    planner.cfg = planner.cfg.replace(sampling=policy)
    return planner
