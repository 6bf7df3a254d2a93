"""A* on a boolean grid: 8-connected, octile heuristic, no corner cutting, optional clearance cost.

Used for the planners' training labels and as their baseline. Cost of a step from cell u to neighbour v:

    step(u, v) = |u - v| * (1 + (p[u] + p[v]) / 2),   p = clearance_weight * exp(-clearance / clearance_scale)

with ``|u - v|`` = 1 or sqrt(2) (cells). ``p >= 0`` so the octile distance stays admissible and consistent, and
the returned path is optimal: its cost equals Dijkstra's on the same graph (tests check against scipy).
A diagonal step is allowed only when both orthogonal cells beside it are free (no corner cutting).

The search runs in a numba-compiled kernel over flat arrays (about 1 ms per 128 x 128 query, see
``bench/astar.py``); without numba the same algorithm runs in pure Python (correct, ~50x slower).
"""

from __future__ import annotations

import heapq
import math

import numpy as np

try:  # numba is a declared dependency; the fallback keeps the module importable without it
    import numba
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None

SQRT2 = math.sqrt(2.0)
DEFAULT_CLEARANCE_SCALE = 3.0  # cells; the penalty falls to 1/e this far from an obstacle
# neighbour offsets (dr, dc); diagonals last
_DR = np.array([-1, 1, 0, 0, -1, -1, 1, 1], np.int64)
_DC = np.array([0, 0, -1, 1, -1, 1, -1, 1], np.int64)


class PathQueryError(ValueError):
    """A malformed query (wrong shapes, cells outside the grid)."""


def clearance_penalty(clearance: np.ndarray | None, weight: float, scale: float) -> np.ndarray | None:
    """Per-cell penalty p = weight * exp(-clearance / scale), or None when there is no clearance cost."""
    if clearance is None or weight == 0.0:
        return None
    if weight < 0 or scale <= 0:
        raise PathQueryError(f"clearance_weight must be >= 0 and clearance_scale > 0 (got {weight}, {scale})")
    return weight * np.exp(-np.asarray(clearance, float) / scale)


def astar(free: np.ndarray, start: tuple[int, int], goal: tuple[int, int], *, clearance: np.ndarray | None = None,
          clearance_weight: float = 0.0, clearance_scale: float = DEFAULT_CLEARANCE_SCALE) -> np.ndarray | None:
    """Shortest 8-connected path on ``free`` (H, W) bool from ``start`` to ``goal`` (row, col).

    clearance: (H, W) distance to the nearest obstacle in cells (e.g. ``world.occupancy.clearance_px``); with
    ``clearance_weight > 0`` paths keep away from obstacles. Returns (K, 2) int cells start -> goal inclusive,
    or None when no path exists (also when start or goal is not free).
    """
    free = np.asarray(free)
    if free.ndim != 2:
        raise PathQueryError(f"free must be a 2-D bool grid, got shape {free.shape}")
    H, W = free.shape
    s, g = _cell(start, H, W, "start"), _cell(goal, H, W, "goal")
    if not (free[s] and free[g]):
        return None
    pen = clearance_penalty(clearance, clearance_weight, clearance_scale)
    if pen is not None and pen.shape != free.shape:
        raise PathQueryError(f"clearance shape {pen.shape} differs from the grid's {free.shape}")
    free_flat = np.ascontiguousarray(free, np.uint8).ravel()
    pen_flat = np.zeros(H * W) if pen is None else np.ascontiguousarray(pen, float).ravel()
    kernel = _astar_numba if _astar_numba is not None else _astar_python
    parent, found = kernel(free_flat, pen_flat, H, W, s[0] * W + s[1], g[0] * W + g[1])
    if not found:
        return None
    cells = [g[0] * W + g[1]]
    while cells[-1] != s[0] * W + s[1]:
        cells.append(int(parent[cells[-1]]))
    flat = np.array(cells[::-1], np.int64)
    return np.stack([flat // W, flat % W], 1)


def path_cost(cells: np.ndarray, *, clearance: np.ndarray | None = None, clearance_weight: float = 0.0,
              clearance_scale: float = DEFAULT_CLEARANCE_SCALE) -> float:
    """The A* objective of a path (same step cost as the search)."""
    c = np.asarray(cells, int)
    step = np.hypot(*np.diff(c, axis=0).T.astype(float))
    pen = clearance_penalty(clearance, clearance_weight, clearance_scale)
    if pen is None:
        return float(step.sum())
    p = pen[c[:, 0], c[:, 1]]
    return float((step * (1 + 0.5 * (p[:-1] + p[1:]))).sum())


def _cell(rc, H, W, name):
    try:
        r, c = int(rc[0]), int(rc[1])
    except (TypeError, ValueError, IndexError) as e:
        raise PathQueryError(f"{name} must be a (row, col) pair of ints, got {rc!r}") from e
    if not (0 <= r < H and 0 <= c < W):
        raise PathQueryError(f"{name} {(r, c)} is outside the {H} x {W} grid")
    return r, c


# ---- kernels ----------------------------------------------------------------------------------------------
def _astar_python(free, pen, H, W, s, g):
    """Reference implementation (heapq); same result as the numba kernel."""
    gr, gc = divmod(g, W)
    INF = math.inf
    gcost = [INF] * (H * W)
    parent = np.full(H * W, -1, np.int64)
    closed = bytearray(H * W)
    gcost[s] = 0.0
    heap = [(0.0, s)]
    dr, dc = _DR.tolist(), _DC.tolist()
    while heap:
        _, u = heapq.heappop(heap)
        if closed[u]:
            continue
        if u == g:
            return parent, True
        closed[u] = 1
        ur, uc = divmod(u, W)
        gu = gcost[u]
        for k in range(8):
            vr, vc = ur + dr[k], uc + dc[k]
            if vr < 0 or vr >= H or vc < 0 or vc >= W:
                continue
            v = vr * W + vc
            if not free[v] or closed[v]:
                continue
            if k >= 4:
                if not free[ur * W + vc] or not free[vr * W + uc]:
                    continue
                step = SQRT2
            else:
                step = 1.0
            nv = gu + step * (1.0 + 0.5 * (pen[u] + pen[v]))
            if nv < gcost[v]:
                gcost[v] = nv
                parent[v] = u
                ddr, ddc = abs(vr - gr), abs(vc - gc)
                h = (ddr + ddc) + (SQRT2 - 2.0) * min(ddr, ddc)
                heapq.heappush(heap, (nv + h, v))
    return parent, False


def _jit(fn):
    """Compile a kernel helper with numba, inlined into its caller at numba's level (as separately compiled
    calls, helpers cost the search about 10 %). Without numba the helper stays plain Python (unused then: the
    pure-Python search is ``_astar_python``)."""
    return numba.njit(cache=True, nogil=True, inline="always")(fn) if numba is not None else fn


@_jit
def _heap_push(hk, hv, n, key, value):
    """Insert (key, value) into the binary min-heap of size n (sift up); returns the new size."""
    j = n
    while j > 0:
        p = (j - 1) // 2
        if hk[p] > key:
            hk[j] = hk[p]
            hv[j] = hv[p]
            j = p
        else:
            break
    hk[j] = key
    hv[j] = value
    return n + 1


def _astar_flat(free, pen, H, W, s, g):  # numba-compiled below; a binary heap on flat arrays
    N = H * W
    gr = g // W
    gc = g - gr * W
    gcost = np.full(N, np.inf)
    parent = np.full(N, -1, np.int64)
    closed = np.zeros(N, np.uint8)
    cap = 8 * N + 8  # every relaxation pushes at most once: 8 per closed cell
    hk = np.empty(cap)
    hv = np.empty(cap, np.int64)
    gcost[s] = 0.0
    hk[0] = 0.0
    hv[0] = s
    n = 1
    while n > 0:
        # pop the root: the last entry moves to the root and sifts down (written out: even inlined, a helper
        # for this loop makes the search 2-3 % slower)
        u = hv[0]
        n -= 1
        lk = hk[n]
        lv = hv[n]
        i = 0
        while True:
            l = 2 * i + 1
            if l >= n:
                break
            r = l + 1
            m = l
            if r < n and hk[r] < hk[l]:
                m = r
            if hk[m] < lk:
                hk[i] = hk[m]
                hv[i] = hv[m]
                i = m
            else:
                break
        if n > 0:
            hk[i] = lk
            hv[i] = lv
        if closed[u]:
            continue
        if u == g:
            return parent, True
        closed[u] = 1
        ur = u // W
        uc = u - ur * W
        gu = gcost[u]
        for k in range(8):  # the 8 neighbours, no corner cutting
            vr = ur + _DR[k]
            vc = uc + _DC[k]
            if vr < 0 or vr >= H or vc < 0 or vc >= W:
                continue
            v = vr * W + vc
            if free[v] == 0 or closed[v]:
                continue
            if k >= 4:
                if free[ur * W + vc] == 0 or free[vr * W + uc] == 0:
                    continue
                step = SQRT2
            else:
                step = 1.0
            nv = gu + step * (1.0 + 0.5 * (pen[u] + pen[v]))
            if nv < gcost[v]:
                gcost[v] = nv
                parent[v] = u
                ddr = abs(vr - gr)
                ddc = abs(vc - gc)
                h = (ddr + ddc) + (SQRT2 - 2.0) * min(ddr, ddc)  # octile distance to the goal
                n = _heap_push(hk, hv, n, nv + h, v)
    return parent, False


_astar_numba = numba.njit(cache=True, nogil=True)(_astar_flat) if numba is not None else None


def grid_graph(free: np.ndarray, *, clearance: np.ndarray | None = None, clearance_weight: float = 0.0,
               clearance_scale: float = DEFAULT_CLEARANCE_SCALE):
    """The search graph as a scipy CSR matrix (H*W nodes, flat index r * W + c) with A*'s step costs.

    For checking A* against ``scipy.sparse.csgraph.dijkstra`` and as the Dijkstra baseline in the benchmark.
    """
    from scipy.sparse import csr_matrix

    free = np.asarray(free, bool)
    H, W = free.shape
    pen = clearance_penalty(clearance, clearance_weight, clearance_scale)
    pen = np.zeros((H, W)) if pen is None else pen
    rows, cols, vals = [], [], []
    rr, cc = np.mgrid[0:H, 0:W]
    for dr, dc in zip(_DR.tolist(), _DC.tolist()):
        vr, vc = rr + dr, cc + dc
        ok = (vr >= 0) & (vr < H) & (vc >= 0) & (vc < W) & free
        vr_c, vc_c = np.clip(vr, 0, H - 1), np.clip(vc, 0, W - 1)
        ok &= free[vr_c, vc_c]
        if dr != 0 and dc != 0:
            ok &= free[vr_c, cc] & free[rr, vc_c]
        step = SQRT2 if (dr != 0 and dc != 0) else 1.0
        u = (rr * W + cc)[ok]
        v = (vr_c * W + vc_c)[ok]
        rows.append(u)
        cols.append(v)
        vals.append(step * (1 + 0.5 * (pen[rr, cc][ok] + pen[vr_c, vc_c][ok])))
    return csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(H * W, H * W))
