"""Grounding detectors behind one interface (:class:`tools.detection.base.Detector`).

``make_detector(config)`` builds the configured one: 'offline' (default, bundled weights, sim-trained) or
'grounding_dino' (transformers; a local checkpoint unless downloads are allowed).
"""

from __future__ import annotations

from tools.detection.base import Detection, Detector, PhraseInfo, box_iou

__all__ = ["Detection", "Detector", "PhraseInfo", "box_iou", "make_detector"]


def make_detector(config) -> Detector:
    from tools.errors import InvalidRequest

    if config.detector == "offline":
        from tools.detection.offline import OfflineDetector
        return OfflineDetector.load(getattr(config, "offline_weights", None))
    if config.detector == "grounding_dino":
        from tools.detection.grounding_dino import GroundingDinoDetector
        return GroundingDinoDetector(config.grounding_dino_model, allow_download=config.allow_download,
                                     text_threshold=config.text_threshold)
    raise InvalidRequest(f"unknown detector {config.detector!r}", "use 'offline' or 'grounding_dino'")
