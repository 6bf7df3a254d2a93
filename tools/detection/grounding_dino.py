"""Grounding DINO through transformers 5 (``AutoProcessor`` + ``AutoModelForZeroShotObjectDetection``).

The prompt is the phrases joined as the model expects: "a blue box. a drawer." (lower case, each ending in a
period). Boxes and scores come from ``processor.post_process_grounded_object_detection(outputs, input_ids,
threshold=..., text_threshold=..., target_sizes=...)``; the phrase a box answers is the prompt phrase whose tokens
carry that query's highest logit (more robust than reading back the decoded token string).

Weights: a hub id or a local directory from settings; ``local_files_only`` unless downloads are explicitly
allowed (the embedded default never downloads).
"""

from __future__ import annotations

import threading

import numpy as np

from tools.detection.base import Detection, PhraseInfo
from tools.detection.text import normalize_phrase
from tools.errors import DependencyUnavailable


class GroundingDinoDetector:
    name = "grounding_dino"

    def __init__(self, model: str, *, allow_download: bool = False, text_threshold: float = 0.25,
                 device: str = "cpu") -> None:
        try:
            import torch
            from transformers import AutoModelForZeroShotObjectDetection, AutoProcessor
        except ImportError as exc:  # pragma: no cover - transformers is installed here
            raise DependencyUnavailable(f"transformers is not installed ({exc})",
                                        "pip install 'agentic-diffusion[grounding-dino]'") from exc
        try:
            self.processor = AutoProcessor.from_pretrained(model, local_files_only=not allow_download)
            self.model = AutoModelForZeroShotObjectDetection.from_pretrained(
                model, local_files_only=not allow_download).to(device).eval()
        except (OSError, ValueError) as exc:
            raise DependencyUnavailable(
                f"could not load Grounding DINO from {model!r} ({type(exc).__name__}: {exc})",
                "point AD_GROUNDING_DINO_MODEL at a local checkpoint directory, allow downloads, or use the "
                "offline detector") from exc
        self._torch = torch
        self.device = device
        self.text_threshold = text_threshold
        self._lock = threading.Lock()  # one forward at a time per loaded model

    def understand(self, phrase: str) -> PhraseInfo:
        p = normalize_phrase(phrase)
        return PhraseInfo(phrase, bool(p), None, "open vocabulary" if p else "empty phrase")

    @staticmethod
    def prompt(phrases: list[str]) -> str:
        return " ".join(f"{normalize_phrase(p)}." for p in phrases)

    def _phrase_spans(self, input_ids: list[int], phrases: list[str]) -> list[int]:
        """Per token: index of the phrase it belongs to, -1 for special tokens and periods."""
        tok = self.processor.tokenizer
        period = tok.convert_tokens_to_ids(".")
        special = set(tok.all_special_ids)
        owner, k = [], 0
        for tid in input_ids:
            if tid in special:
                owner.append(-1)
            elif tid == period:
                owner.append(-1)
                k += 1
            else:
                owner.append(min(k, len(phrases) - 1))
        return owner

    def detect(self, image: np.ndarray, phrases: list[str], *, threshold: float = 0.3,
               depth: np.ndarray | None = None) -> list[Detection]:
        del depth  # RGB-only model: the parameter keeps the one Detector interface
        torch = self._torch
        phrases = [p for p in phrases if normalize_phrase(p)]
        if not phrases:
            return []
        h, w = image.shape[:2]
        with self._lock:
            inputs = self.processor(images=image, text=self.prompt(phrases), return_tensors="pt").to(self.device)
            with torch.no_grad():
                outputs = self.model(**inputs)
            results = self.processor.post_process_grounded_object_detection(
                outputs, inputs.input_ids, threshold=threshold, text_threshold=self.text_threshold,
                target_sizes=[(h, w)])[0]
        # post-processing keeps, in query order, the queries whose best token probability exceeds threshold
        probs = outputs.logits.sigmoid()[0]                      # (Q, max_text_len)
        ids = inputs.input_ids[0].tolist()
        owner = np.array(self._phrase_spans(ids, phrases) + [-1] * (probs.shape[1] - len(ids)))[: probs.shape[1]]
        kept = torch.nonzero(probs.max(-1).values > threshold).flatten().tolist()
        dets = []
        for q, score, box in zip(kept, results["scores"].tolist(), results["boxes"].tolist()):
            p = probs[q].numpy().copy()
            p[owner < 0] = -1
            k = int(owner[int(np.argmax(p))]) if (owner >= 0).any() else 0
            x0, y0, x1, y1 = box
            dets.append(Detection((float(np.clip(y0, 0, h)), float(np.clip(x0, 0, w)), float(np.clip(y1, 0, h)),
                                   float(np.clip(x1, 0, w))), float(score), phrases[max(k, 0)], None))
        return sorted(dets, key=lambda d: -d.score)
