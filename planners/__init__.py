"""Diffusion planners (top view, FPV), their datasets, training and committed weights.

    from planners import load_planner
    planner = load_planner("topview")            # weights from planners/weights/topview.pt
    res = planner.plan(image, start_px, goal_px)  # fast sampler; steps=100 for the paper's full DDPM
    waypoints = planner.to_world(res.path_px, camera)
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
PLANNERS = ("topview", "fpv")


def weights_path(name: str) -> Path:
    return WEIGHTS_DIR / f"{name}.pt"


def load_planner(name: str, weights: str | Path | None = None):
    """'topview' -> TopViewPlanner, 'fpv' -> FPVPlanner, from committed weights (or a checkpoint path). It
    samples as ``planners.config.TOPVIEW`` / ``FPV`` say today: sampling is inference policy, not part of the
    weights (the checkpoint's copy records what its training run used)."""
    from planners.config import FPV, TOPVIEW

    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; choose one of {PLANNERS}")
    path = Path(weights) if weights is not None else weights_path(name)
    if name == "topview":
        from planners.topview import TopViewPlanner as cls
    else:
        from planners.fpv import FPVPlanner as cls
    planner = cls.from_checkpoint(path)
    policy = replace((TOPVIEW if name == "topview" else FPV).sampling, T=planner.cfg.sampling.T)  # T is trained
    planner.cfg = planner.cfg.replace(sampling=policy)
    return planner


__all__ = ["load_planner", "weights_path", "WEIGHTS_DIR", "PLANNERS"]
