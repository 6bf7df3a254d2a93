"""The diffusion planner: network + schedule + normaliser + decoder behind one ``plan(...)`` call.

``DiffusionPlanner`` is view-agnostic; ``planners.topview.TopViewPlanner`` and ``planners.fpv.FPVPlanner`` add
the mapping from image paths to world waypoints through their camera.

    plan(image (H, W, 3) uint8, start (row, col), goal (row, col)) -> PlanResult
        path_px (K, 2) float (row, col), start -> goal; empty (0, 2) when no candidate passed the checks
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy import ndimage

from planners.config import PlannerConfig
from planners.diffusion.decode import DecodeResult, decode_mask
from planners.diffusion.sampler import sample
from planners.diffusion.schedule import NoiseSchedule
from planners.diffusion.unet import ConditionalUNet
from planners.masks import TRAJ, ImageNormalizer, endpoint_masks_torch, with_occupancy
from world.geometry import path_length


class PlannerInputError(ValueError):
    """Bad input to ``plan``: wrong image shape/dtype, start or goal outside the image, bad options."""


@dataclass(frozen=True)
class Candidate:
    index: int
    ok: bool  # decoded and passed every validity check
    reason: str  # why it failed ('' when ok)
    path_px: np.ndarray | None
    length_px: float
    min_clearance_px: float | None  # distance to the nearest occupied pixel (when an occupancy was given)


@dataclass(frozen=True)
class PlanResult:
    path_px: np.ndarray  # (K, 2) float (row, col) in the input image's pixels, start -> goal
    success: bool
    chosen: int  # index of the selected candidate, -1 when none passed
    candidates: list[Candidate]
    timing: dict[str, float]  # encode_ms, sample_ms, decode_ms, total_ms
    sampler: str  # 'ddpm-100' | 'ddim-N'
    masks: np.ndarray = field(repr=False)  # (K, H, W) predicted trajectory probability, model resolution

    @property
    def raw_success(self) -> bool:
        """Whether the first candidate alone (no selection) passed the checks."""
        return bool(self.candidates and self.candidates[0].ok)

    def to_dict(self) -> dict:
        return {"path_px": self.path_px.tolist(), "success": self.success, "chosen": self.chosen,
                "sampler": self.sampler, "timing": self.timing,
                "candidates": [{"index": c.index, "ok": c.ok, "reason": c.reason, "length_px": c.length_px}
                               for c in self.candidates]}


def _min_clearance(path: np.ndarray, clearance: np.ndarray) -> float:
    rc = np.rint(path).astype(int)
    return float(clearance[rc[:, 0], rc[:, 1]].min())


class DiffusionPlanner:
    """Samples K candidate masks in one batch, decodes each, keeps the shortest valid one."""

    def __init__(self, model: ConditionalUNet, cfg: PlannerConfig, normalizer: ImageNormalizer,
                 info: dict | None = None):
        self.model, self.cfg, self.normalizer = model.eval(), cfg, normalizer
        self.schedule = NoiseSchedule(cfg.sampling.T)
        self.info = info or {}

    @property
    def image_hw(self) -> tuple[int, int]:
        return self.cfg.image_hw

    @property
    def size(self) -> int:
        """Side of a square input (top view); see ``image_hw`` for rectangular ones."""
        return self.cfg.image_hw[1]

    # ---- input handling ----------------------------------------------------------------------------
    def _prepare_image(self, image, depth) -> np.ndarray:
        img = np.asarray(image)
        if img.ndim != 3 or img.shape[2] != 3:
            raise PlannerInputError(f"image must be (H, W, 3) RGB, got shape {img.shape}")
        if img.shape[:2] != self.image_hw:
            raise PlannerInputError(f"image is {img.shape[0]}x{img.shape[1]} (rows x cols) but this planner takes "
                                    f"{self.image_hw[0]}x{self.image_hw[1]}; render with a camera of that size")
        x = img.astype(np.float32)
        if self.cfg.depth_channel:
            if depth is None:
                raise PlannerInputError("this planner is conditioned on RGB-D: pass depth=(H, W) metres")
            d = np.asarray(depth, np.float32)
            if d.shape != img.shape[:2]:
                raise PlannerInputError(f"depth shape {d.shape} does not match the image {img.shape[:2]}")
            x = np.concatenate([x, np.nan_to_num(d, nan=0.0, posinf=0.0)[..., None]], -1)
        return x

    def _check_point(self, name: str, p) -> np.ndarray:
        p = np.asarray(p, float).reshape(-1)
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise PlannerInputError(f"{name} must be a (row, col) pixel, got {p!r}")
        h, w = self.image_hw
        if not (-0.5 <= p[0] <= h - 0.5 and -0.5 <= p[1] <= w - 0.5):  # anywhere on the image's pixels
            raise PlannerInputError(f"{name} {tuple(p)} lies outside the {h}x{w} image")
        return p

    # ---- the plan ---------------------------------------------------------------------------------------
    def plan(self, image, start, goal, *, seed: int = 0, steps: int | None = None, candidates: int | None = None,
             occupancy: np.ndarray | None = None, depth: np.ndarray | None = None,
             check: Callable[[np.ndarray], str] | None = None,
             prefer: Callable[[np.ndarray], bool] | None = None,
             decode_around_obstacles: bool = True, first_batch: int | None = None) -> PlanResult:
        """Plan from ``start`` to ``goal`` (pixels (row, col)) in ``image``.

        steps: None -> the fast sampler (``cfg.sampling.fast_steps`` DDIM steps); T (100) -> full DDPM.
        candidates: K (default ``cfg.sampling.candidates``), sampled ``first_batch`` (default
        ``cfg.sampling.first_batch``) first and the rest only when none of those passes; ``first_batch=0``
        samples all K in one pass. occupancy: (H, W) bool of inflated obstacles the
        system knows (tracked obstacles / map); candidates crossing it are rejected. check: an extra test,
        path_px -> '' if acceptable else the reason to reject it (the FPV planner checks the floor path against
        its depth-sensed obstacles). prefer: path_px -> bool; when some valid candidates are preferred (e.g. keep
        a safety margin), the shortest of those is chosen, else the shortest valid one.
        decode_around_obstacles: the network is conditioned on ``occupancy`` (when ``cfg.occupancy_channel``),
        the sampler inpaints its pixels as not-trajectory (``cfg.sampling.inpaint_occupancy``) and the decoder
        keeps the chain off them inside the mask's corridor (see ``decode_mask``); False samples and decodes from
        the image alone, the occupancy only checks the result (the benchmark reports both).
        """
        t_all = time.perf_counter()
        sc = self.cfg.sampling
        k = sc.candidates if candidates is None else int(candidates)
        first_batch = sc.first_batch if first_batch is None else int(first_batch)
        n_steps = sc.fast_steps if steps is None else int(steps)
        if k < 1 or not 1 <= n_steps <= self.schedule.T:
            raise PlannerInputError(f"need candidates >= 1 and 1 <= steps <= {self.schedule.T}; got {k}, {n_steps}")
        x = self._prepare_image(image, depth)
        s, g = self._check_point("start", start), self._check_point("goal", goal)
        occ = None
        if occupancy is not None:
            occ = np.array(occupancy, bool)
            if occ.shape != self.image_hw:
                raise PlannerInputError(f"occupancy shape {occ.shape} must match the image {self.image_hw}")
            for p in (s, g):  # the endpoints are where the caller asked to be: never occupied
                occ[int(round(p[0])), int(round(p[1]))] = False
        gen = torch.Generator().manual_seed(int(seed))
        clear_map = None
        if occ is not None:
            clear_map = ndimage.distance_transform_edt(~occ) if occ.any() else np.full(occ.shape, 1e9)
        blocked = occ if decode_around_obstacles else None
        forbid = torch.from_numpy(blocked)[None] if blocked is not None and sc.inpaint_occupancy else None
        if self.cfg.occupancy_channel:  # the network sees the map too (not in the blind mode: image alone)
            x = with_occupancy(x, blocked)
        batches = [first_batch, k - first_batch] if 0 < first_batch < k else [k]
        cands, probs, t_enc, t_sample, t_decode = [], [], 0.0, 0.0, 0.0
        with torch.inference_mode():
            t0 = time.perf_counter()
            feats = self.model.encode(self.normalizer(x[None]))
            known = endpoint_masks_torch(torch.from_numpy(s[None]), torch.from_numpy(g[None]), self.image_hw,
                                         self.cfg.endpoint_radius_px)
            t_enc = time.perf_counter() - t0
            for n_batch in batches:
                if any(c.ok for c in cands):
                    break  # the first batch found a valid path: the rest of the K are not needed
                t1 = time.perf_counter()
                x0 = sample(self.model, self.schedule, feats, known, candidates=n_batch,
                            steps=None if n_steps >= self.schedule.T else n_steps, generator=gen, forbid=forbid)
                t2 = time.perf_counter()
                prob = ((x0[:, TRAJ] + 1) / 2).numpy()
                cands += [self._check_candidate(len(cands) + j, decode_mask(m, s, g, threshold=sc.mask_threshold,
                                                                            max_gap_px=sc.max_gap_px, blocked=blocked),
                                                s, g, clear_map, check)
                          for j, m in enumerate(prob)]
                probs.append(prob)
                t_sample += t2 - t1
                t_decode += time.perf_counter() - t2
        prob = np.concatenate(probs)
        ok = [c for c in cands if c.ok]
        if prefer is not None:
            ok = [c for c in ok if prefer(c.path_px)] or ok
        best = min(ok, key=lambda c: c.length_px) if ok else None
        timing = {"encode_ms": t_enc * 1e3, "sample_ms": t_sample * 1e3, "decode_ms": t_decode * 1e3,
                  "total_ms": (time.perf_counter() - t_all) * 1e3}
        return PlanResult(path_px=best.path_px if best else np.zeros((0, 2)), success=best is not None,
                          chosen=best.index if best else -1, candidates=cands, timing=timing,
                          sampler="ddpm-100" if n_steps >= self.schedule.T else f"ddim-{n_steps}", masks=prob)

    def _check_candidate(self, i: int, dec: DecodeResult, s, g, clear_map, check) -> Candidate:
        if not dec.ok:
            return Candidate(i, False, f"decode: {dec.reason}", None, float("inf"), None)
        path = dec.path_px
        length = path_length(path)
        clear = None
        if clear_map is not None:
            clear = _min_clearance(path, clear_map)
            if clear <= 0:
                return Candidate(i, False, "collides with a known obstacle", path, length, clear)
        straight = float(np.hypot(*(g - s)))
        if length > self.cfg.sampling.max_length_factor * straight + 10:
            return Candidate(i, False, f"absurdly long ({length:.0f} px for {straight:.0f} px)", path, length, clear)
        if check is not None:
            why = check(path)
            if why:
                return Candidate(i, False, why, path, length, clear)
        return Candidate(i, True, "", path, length, clear)
