"""The offline default detector: a small CNN trained on simulator renders of both views, plus a sentence-embedding
text side that maps phrases onto its categories.

It reads pixels only: the RGB image and, for weights built with ``in_depth`` (see
:mod:`tools.detection.network`), the FPV depth image passed as ``detect(..., depth=)``; without one (the top
view, or a caller that has none) the depth channel is "no depth". RGB-only weights ignore ``depth``. Text
conditioning is by category: the phrase is matched to a category (:mod:`tools.detection.text`), and that
category's heat map is decoded. A phrase that matches no category gives no detections, and :meth:`understand`
says why, so the tool can tell the user to rephrase.

Weights (``tools/weights/offline_detector.pt``, ~3.5 MB) carry the network, its normaliser, the category list
and the text vocabulary, so they never travel without what they need. Train with
``python -m training.detector_train`` (see docs/tools.md; its training data: ``training.detector_dataset``).
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from tools.detection.base import Detection, PhraseInfo, box_iou
from tools.detection.network import CenterDetector, cell_centres, encode_depth
from tools.detection.text import PhraseMatcher, normalize_phrase
from tools.errors import DependencyUnavailable

DEFAULT_WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "offline_detector.pt"


def _for_inference(model: CenterDetector) -> CenterDetector:
    """``model``, changed in place, for inference only: eval mode, each BatchNorm folded into its convolution,
    channels-last memory. The same function (to float rounding), ~15 % faster on a CPU."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    model = model.eval()
    for mod in model.modules():
        if isinstance(mod, torch.nn.Sequential) and len(mod) >= 2 and isinstance(mod[0], torch.nn.Conv2d) \
                and isinstance(mod[1], torch.nn.BatchNorm2d):
            mod[0] = fuse_conv_bn_eval(mod[0], mod[1])
            mod[1] = torch.nn.Identity()
    return model.to(memory_format=torch.channels_last)


class OfflineDetector:
    name = "offline"

    def __init__(self, model: CenterDetector, categories: list[str], matcher: PhraseMatcher,
                 mean: np.ndarray, std: np.ndarray, info: dict | None = None) -> None:
        self.model = _for_inference(model)
        self.categories = list(categories)
        self.matcher = matcher
        self.mean = torch.as_tensor(np.asarray(mean, np.float32)).view(1, 3, 1, 1)
        self.std = torch.as_tensor(np.asarray(std, np.float32)).view(1, 3, 1, 1)
        self.info = info or {}
        self._lock = threading.Lock()
        self._last: tuple | None = None  # (key, peaks, ltrb): one forward per image even for many phrases

    # ---- loading ------------------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path | None = None) -> "OfflineDetector":
        path = Path(path or DEFAULT_WEIGHTS)
        if not path.exists():
            raise DependencyUnavailable(f"offline detector weights not found at {path}",
                                        "train them with `python -m training.detector_train` or set "
                                        "AD_DETECTOR=grounding_dino with a local checkpoint")
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
        model = CenterDetector(len(ckpt["categories"]), tuple(ckpt["width"]), int(ckpt.get("extra", 0)),
                               bool(ckpt.get("in_depth", False)))  # files from before depth input are RGB
        model.load_state_dict(ckpt["state_dict"])
        emb = ckpt.get("name_embeddings")
        matcher = PhraseMatcher(ckpt["vocabulary"], name_embeddings=None if emb is None else np.asarray(emb),
                                **ckpt.get("matcher", {}))
        return cls(model, ckpt["categories"], matcher, ckpt["mean"], ckpt["std"], ckpt.get("info"))

    # ---- text side ----------------------------------------------------------------------------------------
    def understand(self, phrase: str) -> PhraseInfo:
        m = self.matcher.match(phrase)
        if m.category is not None:
            how = "exact name" if m.similarity >= 0.999 else f"paraphrase of '{m.matched_name}' (cos {m.similarity:.2f})"
            return PhraseInfo(phrase, True, m.category, how)
        if not normalize_phrase(phrase):
            return PhraseInfo(phrase, False, None, "empty phrase")
        if m.similarity >= self.matcher.min_similarity:
            note = (f"ambiguous: '{m.matched_name}' and '{self.matcher.display_name(m.runner_up)}' fit almost equally "
                    f"(cos {m.similarity:.2f} vs {m.runner_up_similarity:.2f}); be more specific")
        else:
            note = (f"matches nothing the offline detector knows (closest: '{m.matched_name}', cos "
                    f"{m.similarity:.2f}); known: {', '.join(self.matcher.display_name(c) for c in self.categories)}")
        return PhraseInfo(phrase, False, None, note)

    # ---- pixels -------------------------------------------------------------------------------------------
    @property
    def uses_depth(self) -> bool:
        return self.model.in_depth

    def heatmaps(self, image: np.ndarray, depth: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(K, h, w) peak probabilities and (4, h, w) ltrb [px] for an (H, W, 3) uint8 image and its optional
        (H, W) metric depth [m] (used only by depth weights)."""
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"expected an (H, W, 3) RGB image, got shape {image.shape}")
        chan = encode_depth(depth, image.shape[:2]) if self.uses_depth else None
        key = (image.shape, hash(np.ascontiguousarray(image).tobytes()), None if chan is None else hash(chan.tobytes()))
        last = self._last
        if last is not None and last[0] == key:
            return last[1], last[2]
        x = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)[None].float() / 255.0
        x = (x - self.mean) / self.std
        if chan is not None:
            x = torch.cat([x, torch.from_numpy(chan)[None, None]], 1)
        with self._lock, torch.inference_mode():
            heat, ltrb = self.model(x.contiguous(memory_format=torch.channels_last))
            heat = torch.sigmoid(heat)
            peaks = heat * (F.max_pool2d(heat, 3, 1, 1) == heat)
        out = peaks[0].numpy(), ltrb[0].numpy()
        self._last = (key, *out)
        return out

    def detect_categories(self, image: np.ndarray, categories: list[str], *, threshold: float = 0.3,
                          max_per_category: int = 10, depth: np.ndarray | None = None
                          ) -> dict[str, list[tuple[tuple[float, float, float, float], float]]]:
        """Category -> [(box, score)] for the given categories, best first (same-category boxes NMS'd at 0.5)."""
        peaks, ltrb = self.heatmaps(image, depth)
        H, W = image.shape[:2]
        rows, cols = (t.numpy() for t in cell_centres(*peaks.shape[1:]))
        out: dict[str, list] = {}
        for cat in dict.fromkeys(categories):
            k = self.categories.index(cat)
            score_map = peaks[k]
            rr, cc = np.nonzero(score_map >= threshold)
            order = np.argsort(-score_map[rr, cc])
            kept: list[tuple[tuple[float, float, float, float], float]] = []
            for i in order:
                r, c = rr[i], cc[i]
                t, l, b, rt = ltrb[:, r, c]
                box = (float(max(0.0, rows[r, c] - t)), float(max(0.0, cols[r, c] - l)),
                       float(min(H, rows[r, c] + b)), float(min(W, cols[r, c] + rt)))
                if all(box_iou(box, kb) < 0.5 for kb, _ in kept):
                    kept.append((box, float(score_map[r, c])))
                if len(kept) >= max_per_category:
                    break
            out[cat] = kept
        return out

    def detect(self, image: np.ndarray, phrases: list[str], *, threshold: float = 0.3,
               depth: np.ndarray | None = None) -> list[Detection]:
        wanted: dict[str, list[str]] = {}
        for p in phrases:
            info = self.understand(p)
            if info.known and info.category is not None:
                wanted.setdefault(info.category, []).append(p)
        if not wanted:
            return []
        found = self.detect_categories(image, list(wanted), threshold=threshold, depth=depth)
        dets = [Detection(box, score, phrase, cat) for cat, boxes in found.items() for box, score in boxes
                for phrase in wanted[cat]]
        return sorted(dets, key=lambda d: -d.score)
