"""Scene builders for the tools tests: hand-placed arena scenes and a context over them.

Scenes are built with ``generate_arena(objects=[fixed SceneObjects], n_distractors=0)`` so the lab walls and
floor come from the generator while every object stands where the test needs it. The ground truth of these
scenes is used only to CHECK results (and for motion capture, which the real system has too).
"""

from __future__ import annotations

import math
import zlib

import numpy as np


def obj(kind: str, x: float, y: float, yaw: float = 0.0, idx: int = 0, **kw):
    from world.catalogue import make_object

    # seeded from the text, not hash(): str hashes change with every process (PYTHONHASHSEED), which gave the
    # same test a different-looking object, and the detector a different picture, on every run
    rng = np.random.default_rng(zlib.crc32(f"{kind}/{idx}".encode()))
    return make_object(kind, f"{kind}_{idx}", x, y, yaw, rng, **kw)


def arena(objects, seed: int = 0, walls=()):
    from sim.generators import generate_arena

    s = generate_arena(seed, objects=list(objects), n_distractors=0, keep_clear=(), min_gap_m=0.0,
                       floor_material="concrete")
    if walls:
        s = s.model_copy(update={"walls": s.walls + tuple(walls)})
    return s


def context(scene, detector=None, drone_start=(0.0, -1.1, 1.0), yaw: float = math.pi / 2, **cfg):
    """A perception/planning context (drone standing still at ``drone_start`` facing ``yaw``)."""
    from tools.context import ToolConfig
    from tools.simulated import simulated_context

    return simulated_context(scene, seed=0, drone_start=drone_start, drone_yaw=yaw, fly=False,
                                 config=ToolConfig(**cfg), detector=detector)
