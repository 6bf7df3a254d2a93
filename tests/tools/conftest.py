"""Shared fixtures for the tools tests (scene builders live in ``scenes.py``)."""

from __future__ import annotations

import pytest

from tests.tools.scenes import arena, obj
from tools.detection.offline import DEFAULT_WEIGHTS


@pytest.fixture(scope="session")
def detector():
    if not DEFAULT_WEIGHTS.exists():
        pytest.skip(f"offline detector weights missing at {DEFAULT_WEIGHTS} (train: python -m training.detector_train)")
    from tools.detection.offline import OfflineDetector

    return OfflineDetector.load()


@pytest.fixture(scope="session")
def views_scene():
    """Drone at (0, -1.1) facing +y at 1 m. A blue box 1.2 m ahead in the open (both views, FPV clear); a yellow
    box partly hidden behind a plant from the drone's point of view (top clear, FPV occluded); a drawer and an
    extinguisher behind it."""
    return arena([obj("blue_box", -0.2, 0.1, size=(0.4, 0.4, 0.4)),
                  obj("plant", 0.22, -0.09, size=(0.3, 0.3, 1.2)),
                  obj("yellow_box", 0.6, 0.5, size=(0.4, 0.4, 0.4), tracked=True),
                  obj("drawer", -0.6, 0.6, yaw=0.0, size=(0.8, 0.45, 0.9)),
                  obj("fire_extinguisher", -0.05, 0.8, size=(0.18, 0.18, 0.6))])
