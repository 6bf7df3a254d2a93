"""Images of a flat textured plane seen by a camera of KNOWN intrinsics, distortion and pose, for calibration tests.

Each output pixel is traced back through OpenCV's own distortion model (``cv2.undistortPoints`` iterated to
convergence) to a ray, intersected with the plane z = 0 and coloured from the plane's texture; 2 x 2 samples per
pixel average the texture the way a sensor's pixel area does; then blur and noise. So the ground truth that the
calibration must recover is exactly the camera used here.
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

SUPERSAMPLE = 2


GRID_STEP_PX = 4  # the distortion field is smooth: exact on this grid, bilinear between (error ~1e-3 px)


@lru_cache(maxsize=4)
def _normalised_rays(K_key: tuple, dist_key: tuple, width: int, height: int) -> np.ndarray:
    """(x, y) of the camera-frame rays (x, y, 1) of the supersampled pixel grid, each (SH, SW)."""
    K, dist = np.array(K_key).reshape(3, 3), np.array(dist_key)
    gu = np.arange(-GRID_STEP_PX, width + 2 * GRID_STEP_PX, GRID_STEP_PX, dtype=float)
    gv = np.arange(-GRID_STEP_PX, height + 2 * GRID_STEP_PX, GRID_STEP_PX, dtype=float)
    pts = np.stack(np.meshgrid(gu, gv), -1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    coarse = cv2.undistortPoints(pts, K, dist, criteria=crit).reshape(len(gv), len(gu), 2)
    offsets = (np.arange(SUPERSAMPLE) + 0.5) / SUPERSAMPLE - 0.5
    us = (np.arange(width)[:, None] + offsets).ravel()
    vs = (np.arange(height)[:, None] + offsets).ravel()
    fu, fv = (us - gu[0]) / GRID_STEP_PX, (vs - gv[0]) / GRID_STEP_PX
    iu, iv = np.floor(fu).astype(int), np.floor(fv).astype(int)
    au, av = (fu - iu)[None, :, None], (fv - iv)[:, None, None]
    top = coarse[iv]
    bottom = coarse[iv + 1]
    und = ((1 - av) * ((1 - au) * top[:, iu] + au * top[:, iu + 1])
           + av * ((1 - au) * bottom[:, iu] + au * bottom[:, iu + 1]))
    return und[..., 0].copy(), und[..., 1].copy()


def render_plane(texture: np.ndarray, plane_to_texture: np.ndarray, K: np.ndarray, dist: np.ndarray,
                 R_wc: np.ndarray, t_wc: np.ndarray, size: tuple[int, int], *, blur_sigma: float = 0.7,
                 noise_sigma: float = 2.0, seed: int = 0, background: int = 90) -> np.ndarray:
    """Grey image (H, W) uint8 of the plane z = 0 whose texture pixel (col, row) is ``plane_to_texture`` (2, 3) @
    (X, Y, 1), seen by the camera (K, dist, camera-to-plane pose R_wc, t_wc)."""
    w, h = size
    xn, yn = _normalised_rays(tuple(np.asarray(K, float).ravel()), tuple(np.asarray(dist, float).ravel()), w, h)
    R = np.asarray(R_wc, float)
    rw = [R[i, 0] * xn + R[i, 1] * yn + R[i, 2] for i in range(3)]  # world rays of camera rays (x, y, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -t_wc[2] / rw[2]
    X = t_wc[0] + s * rw[0]
    Y = t_wc[1] + s * rw[1]
    A = np.asarray(plane_to_texture, float)
    col = (A[0, 0] * X + A[0, 1] * Y + A[0, 2]).astype(np.float32)
    row = (A[1, 0] * X + A[1, 1] * Y + A[1, 2]).astype(np.float32)
    behind = ~(s > 0)
    col[behind], row[behind] = -1e6, -1e6
    fine = cv2.remap(texture, col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=background)
    img = fine.reshape(h, SUPERSAMPLE, w, SUPERSAMPLE).astype(np.float64).mean((1, 3))
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    img = img + np.random.default_rng(seed).normal(0.0, noise_sigma, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


# ---- boards ---------------------------------------------------------------------------------------------------
def chessboard_texture(squares: tuple[int, int], square_m: float, px_per_square: int = 40):
    """(texture, plane_to_texture): board frame x right, y down, origin at the first inner corner (OpenCV's
    object points), one square of white margin."""
    cols, rows = squares
    margin = px_per_square
    tex = np.full((rows * px_per_square + 2 * margin, cols * px_per_square + 2 * margin), 235, np.uint8)
    for r in range(rows):
        for c in range(cols):
            if (r + c) % 2 == 0:
                y0, x0 = margin + r * px_per_square, margin + c * px_per_square
                tex[y0:y0 + px_per_square, x0:x0 + px_per_square] = 20
    ppm = px_per_square / square_m
    off = margin + px_per_square - 0.5  # board point (0, 0) is the corner after the first square
    return tex, np.array([[ppm, 0, off], [0, ppm, off]])


def charuco_texture(board: cv2.aruco.CharucoBoard, px_per_square: int = 60):
    cols, rows = board.getChessboardSize()
    margin = px_per_square // 2
    tex = board.generateImage((cols * px_per_square + 2 * margin, rows * px_per_square + 2 * margin), None, margin, 1)
    ppm = px_per_square / board.getSquareLength()
    return tex, np.array([[ppm, 0, margin - 0.5], [0, ppm, margin - 0.5]])


def rot(axis: str, deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def board_views(center: np.ndarray, n: int, distance_m: float, seed: int = 0):
    """``n`` camera-to-board poses looking at ``center`` (board z = 0, camera on its -z side) from varied angles."""
    rng = np.random.default_rng(seed)
    poses = []
    for i in range(n):
        R = rot("x", rng.uniform(-35, 35)) @ rot("y", rng.uniform(-35, 35)) @ rot("z", rng.uniform(-20, 20))
        d = distance_m * rng.uniform(0.85, 1.2)
        aim = center + np.r_[rng.uniform(-0.5, 0.5, 2) * distance_m * 0.5, 0.0]  # boards reach the corners
        poses.append((R, aim - d * R[:, 2]))
    return poses


# ---- the floor with markers ----------------------------------------------------------------------------------
def floor_texture(markers: list[tuple[int, float, float, float]], marker_size_m: float, dictionary_name: str,
                  extent_m: tuple[float, float, float, float], px_per_m: float = 300.0, seed: int = 0):
    """(texture, plane_to_texture, placed) of a grey, mottled floor (x right, y up like a map) with ArUco markers
    (id, x, y, yaw in multiples of 90 deg) on white squares; ``placed`` lists each marker's centre as drawn
    (snapped to the texture's pixel grid: the survey the calibration is given)."""
    xmin, xmax, ymin, ymax = extent_m
    W, H = int(round((xmax - xmin) * px_per_m)), int(round((ymax - ymin) * px_per_m))
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.normal(120, 25, (H, W)), (0, 0), 4).clip(0, 255).astype(np.uint8)
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary_name))
    side = int(round(marker_size_m * px_per_m))
    placed = []
    for mid, x, y, yaw in markers:
        img = cv2.aruco.generateImageMarker(dictionary, mid, side, None, 1)
        img = np.rot90(img, int(round(yaw / (math.pi / 2))) % 4)
        c, r = (x - xmin) * px_per_m, (ymax - y) * px_per_m
        r0, c0 = int(round(r - side / 2)), int(round(c - side / 2))
        pad = side // 6
        tex[r0 - pad:r0 + side + pad, c0 - pad:c0 + side + pad] = 245
        tex[r0:r0 + side, c0:c0 + side] = img
        placed.append((mid, xmin + (c0 + side / 2) / px_per_m, ymax - (r0 + side / 2) / px_per_m, yaw))
    # texture pixel (col, row) covers [col - 0.5, col + 0.5]: the floor point at the left edge of pixel 0 is xmin
    A = np.array([[px_per_m, 0, -xmin * px_per_m - 0.5], [0, -px_per_m, ymax * px_per_m - 0.5]])
    return tex, A, placed
