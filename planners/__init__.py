"""Diffusion planners (top view, FPV): inference only. Their datasets and training live in ``training/``, the
benchmark's judging in ``bench/``.

    from planners import load_planner
    planner = load_planner("topview")            # weights from planners/weights/topview.pt
    res = planner.plan(image, start_px, goal_px)  # fast sampler; steps=100 for the paper's full DDPM
    waypoints = planner.to_world(res.path_px, camera)
"""

from __future__ import annotations

from planners.checkpoint import PLANNERS, WEIGHTS_DIR, load_planner, weights_path

__all__ = ["load_planner", "weights_path", "WEIGHTS_DIR", "PLANNERS"]
