"""Diffusion planners (top view, FPV), their datasets, training and committed weights.

    from planners import load_planner
    planner = load_planner("topview")            # weights from planners/weights/topview.pt
    res = planner.plan(image, start_px, goal_px)  # fast sampler; steps=100 for the paper's full DDPM
    waypoints = planner.to_world(res.path_px, camera)
"""

from __future__ import annotations

from pathlib import Path

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
PLANNERS = ("topview", "fpv")


def weights_path(name: str) -> Path:
    return WEIGHTS_DIR / f"{name}.pt"


def load_planner(name: str, weights: str | Path | None = None):
    """'topview' -> TopViewPlanner, 'fpv' -> FPVPlanner, from committed weights (or a checkpoint path)."""
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; choose one of {PLANNERS}")
    path = Path(weights) if weights is not None else weights_path(name)
    if name == "topview":
        from planners.topview import TopViewPlanner as cls
    else:
        from planners.fpv import FPVPlanner as cls
    return cls.from_checkpoint(path)


__all__ = ["load_planner", "weights_path", "WEIGHTS_DIR", "PLANNERS"]
