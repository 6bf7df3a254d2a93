"""Mask -> ordered start-to-goal path that follows the predicted trajectory mask.

The decoder finds the cheapest 8-connected pixel chain from the start pixel to the goal pixel, where stepping
onto a pixel costs its length times ``1 + 4 (1 - p)`` (p = predicted trajectory probability), and only pixels
within 2 px of the marked set (p > threshold) are allowed. So the chain runs along the ridge of the mask.
It then counts the pixels of the chain the mask does NOT mark: more than ``max_gap_px`` of them and the decode
has failed (a broken or absent mask is a planner failure; it is never bridged by searching the image).

``blocked`` (the inflated obstacles the system knows) removes pixels from that corridor: the chain may shift
sideways within the predicted stroke to keep off a known obstacle it would otherwise graze, but it still has to
follow marked pixels, so a mask that runs through an obstacle fails to connect instead of being re-routed.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from world.geometry import path_length

_OFFSETS = np.array([(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)])
_STEP_LEN = np.hypot(_OFFSETS[:, 0], _OFFSETS[:, 1])


@dataclass(frozen=True)
class DecodeResult:
    path_px: np.ndarray | None  # (K, 2) float (row, col), start ... goal; None when the decode failed
    ok: bool
    gap_px: int  # chain pixels the mask does not mark
    reason: str = ""

    @property
    def length_px(self) -> float:
        return path_length(self.path_px)


@lru_cache(maxsize=8)
def _grid_edges(h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All 8-neighbour edges of an h x w grid: (src, dst, length) flat-index arrays."""
    rr, cc = np.mgrid[0:h, 0:w]
    src, dst, ln = [], [], []
    for (dr, dc), L in zip(_OFFSETS, _STEP_LEN):
        r2, c2 = rr + dr, cc + dc
        ok = (r2 >= 0) & (r2 < h) & (c2 >= 0) & (c2 < w)
        src.append((rr * w + cc)[ok])
        dst.append((r2 * w + c2)[ok])
        ln.append(np.full(ok.sum(), L))
    return np.concatenate(src), np.concatenate(dst), np.concatenate(ln)


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    out = mask.copy()
    for _ in range(r):
        g = out.copy()
        g[1:] |= out[:-1]
        g[:-1] |= out[1:]
        g[:, 1:] |= out[:, :-1]
        g[:, :-1] |= out[:, 1:]
        g[1:, 1:] |= out[:-1, :-1]
        g[:-1, :-1] |= out[1:, 1:]
        g[1:, :-1] |= out[:-1, 1:]
        g[:-1, 1:] |= out[1:, :-1]
        out = g
    return out


def decode_mask(prob: np.ndarray, start_rc, goal_rc, *, threshold: float = 0.5, max_gap_px: int = 3,
                corridor_px: int = 2, blocked: np.ndarray | None = None) -> DecodeResult:
    """prob: (H, W) trajectory probability in [0, 1]; start/goal: (row, col) -> ordered path or a failure.
    blocked: optional (H, W) bool of known (inflated) obstacle pixels the chain may not enter."""
    prob = np.asarray(prob, float)
    h, w = prob.shape
    for name, p in (("start", start_rc), ("goal", goal_rc)):
        if not (-0.5 <= p[0] <= h - 0.5 and -0.5 <= p[1] <= w - 0.5):
            return DecodeResult(None, False, 0, f"{name} {tuple(p)} outside the {h}x{w} mask")
    s = (min(max(int(round(start_rc[0])), 0), h - 1), min(max(int(round(start_rc[1])), 0), w - 1))
    g = (min(max(int(round(goal_rc[0])), 0), h - 1), min(max(int(round(goal_rc[1])), 0), w - 1))
    marked = prob > threshold
    allowed = _dilate(marked, corridor_px)
    if blocked is not None:
        allowed &= ~np.asarray(blocked, bool)
    allowed[s], allowed[g] = True, True
    src, dst, ln = _grid_edges(h, w)
    flat_allowed = allowed.ravel()
    keep = flat_allowed[src] & flat_allowed[dst]
    src, dst, ln = src[keep], dst[keep], ln[keep]
    cost = ln * (1.0 + 4.0 * (1.0 - prob.ravel()[dst])) + 1e-6
    graph = csr_matrix((cost, (src, dst)), shape=(h * w, h * w))
    si, gi = s[0] * w + s[1], g[0] * w + g[1]
    dist, pred = dijkstra(graph, indices=si, return_predecessors=True)
    if not np.isfinite(dist[gi]):
        return DecodeResult(None, False, 0, "the mask does not connect start and goal")
    chain = [gi]
    while chain[-1] != si:
        chain.append(int(pred[chain[-1]]))
    chain = np.array(chain[::-1])
    rc = np.stack([chain // w, chain % w], 1)
    gap = int((~marked.ravel()[chain[1:-1]]).sum())
    if gap > max_gap_px:
        return DecodeResult(None, False, gap, f"path crosses {gap} unmarked pixels (> {max_gap_px})")
    path = rc.astype(float) if len(rc) > 1 else np.repeat(rc, 2, 0).astype(float)  # same pixel: start, goal
    path[0], path[-1] = np.asarray(start_rc, float), np.asarray(goal_rc, float)  # exact (sub-pixel) endpoints
    return DecodeResult(path, True, gap)
