"""Polyline helpers shared by the planners, the tools and the benchmarks (one definition each)."""

from __future__ import annotations

import math

import numpy as np


def path_length(points: np.ndarray | None, resolution: float = 1.0) -> float:
    """Euclidean length of a polyline (K, D) of any dimension, times ``resolution`` (e.g. m per grid cell);
    ``inf`` for None (no path), 0 for fewer than two points."""
    if points is None:
        return math.inf
    p = np.asarray(points, float)
    if len(p) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum() * resolution)


def densify(points: np.ndarray, step: float) -> np.ndarray:
    """The polyline resampled so that consecutive points are at most ``step`` apart; every input vertex is kept,
    none is repeated (a collision check over the result sees every stretch of the path)."""
    p = np.asarray(points, float)
    if len(p) < 2:
        return p.copy()
    out = [p[:1]]
    for a, b in zip(p[:-1], p[1:]):
        n = max(1, math.ceil(float(np.linalg.norm(b - a)) / step))
        out.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    return np.concatenate(out)
