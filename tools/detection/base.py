"""The one detector interface: image + phrases -> boxes, scores and the phrase each box answers.

Boxes are (row_min, col_min, row_max, col_max) in pixels of the input image (row/col convention of the
project; Grounding DINO's (x0, y0, x1, y1) is converted at its adapter). The goal pixel of a detection is the
box centre (the paper). Detections below the threshold (default 0.3, the paper) are dropped by the detector.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Detection:
    box: tuple[float, float, float, float]  # row_min, col_min, row_max, col_max [px]
    score: float                            # [0, 1]
    phrase: str                             # the input phrase this box answers
    category: str | None = None             # the detector's category for the phrase (offline detector)

    @property
    def center(self) -> tuple[float, float]:
        return 0.5 * (self.box[0] + self.box[2]), 0.5 * (self.box[1] + self.box[3])


@dataclass(frozen=True)
class PhraseInfo:
    """How a detector understood a phrase. ``known=False``: the detector cannot look for it at all."""

    phrase: str
    known: bool
    category: str | None
    note: str


@runtime_checkable
class Detector(Protocol):
    name: str

    def detect(self, image: np.ndarray, phrases: list[str], *, threshold: float = 0.3,
               depth: np.ndarray | None = None) -> list[Detection]:
        """``image`` (H, W, 3) uint8 RGB, ``depth`` its optional (H, W) metric depth [m] (the FPV camera's;
        detectors that cannot use it ignore it); returns detections (any number per phrase), best score first."""
        ...

    def understand(self, phrase: str) -> PhraseInfo:
        """Whether (and as what) the detector can look for ``phrase``."""
        ...


def box_iou(a, b) -> float:
    r0, c0 = max(a[0], b[0]), max(a[1], b[1])
    r1, c1 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, r1 - r0) * max(0.0, c1 - c0)
    ua = max(0.0, a[2] - a[0]) * max(0.0, a[3] - a[1]) + max(0.0, b[2] - b[0]) * max(0.0, b[3] - b[1]) - inter
    return inter / ua if ua > 0 else 0.0
