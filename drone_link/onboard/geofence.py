"""The onboard geofence: the arena box shrunk by a margin, floor to below the ceiling."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

SIDE_MARGIN_M = 0.2  # the geofence keeps this far inside the arena's walls (the tools validate goals against it)
CEILING_MARGIN_M = 0.3  # ... and this far below its ceiling


@dataclass(frozen=True)
class Geofence:
    """Axis-aligned box [m] the vehicle must stay in (world ENU)."""

    xmin: float
    xmax: float
    ymin: float
    ymax: float
    zmin: float = 0.0
    zmax: float = 2.3

    @classmethod
    def from_arena(cls, arena, margin: float = SIDE_MARGIN_M, ceiling_margin: float = CEILING_MARGIN_M) -> "Geofence":
        """From ``world.scene.Arena`` (or anything with xmin…ymax, ceiling): shrink by ``margin`` sideways and keep
        ``ceiling_margin`` below the ceiling."""
        return cls(arena.xmin + margin, arena.xmax - margin, arena.ymin + margin, arena.ymax - margin, 0.0,
                   arena.ceiling - ceiling_margin)

    @property
    def lo(self) -> np.ndarray:
        return np.array([self.xmin, self.ymin, self.zmin])

    @property
    def hi(self) -> np.ndarray:
        return np.array([self.xmax, self.ymax, self.zmax])

    def contains(self, p: np.ndarray, tol: float = 0.0) -> bool:
        x, y, z = float(p[0]), float(p[1]), float(p[2])  # plain floats: this runs every control step
        return (self.xmin - tol <= x <= self.xmax + tol and self.ymin - tol <= y <= self.ymax + tol
                and self.zmin - tol <= z <= self.zmax + tol)

    def first_violation(self, points: np.ndarray) -> str | None:
        """None if every point (n, 3) is inside, else a sentence naming the first point outside."""
        pts = np.asarray(points, float).reshape(-1, 3)
        bad = np.flatnonzero(np.any((pts < self.lo) | (pts > self.hi), axis=1))
        if not len(bad):
            return None
        i = int(bad[0])
        x, y, z = pts[i]
        return (f"waypoint {i} ({x:.2f}, {y:.2f}, {z:.2f}) is outside the geofence x∈[{self.xmin:.2f}, "
                f"{self.xmax:.2f}] y∈[{self.ymin:.2f}, {self.ymax:.2f}] z∈[{self.zmin:.2f}, {self.zmax:.2f}]")

    def clamp(self, p: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(p, float), self.lo, self.hi)

    def admit_path(self, points: np.ndarray, start_tolerance: float) -> tuple[np.ndarray | None, str | None]:
        """A leg's waypoints as the node will fly them, or None and why. The first waypoint is the drone's own
        position when the ground planned: a drone pushed up to ``start_tolerance`` outside (which the breach
        check tolerates) gets it clamped inside, so the leg leads it back in instead of being refused; every
        other waypoint must be inside."""
        pts = np.array(points, float).reshape(-1, 3)
        if len(pts) and self.contains(pts[0], start_tolerance):
            pts[0] = self.clamp(pts[0])
        why = self.first_violation(pts)
        return (None, why) if why is not None else (pts, None)

    def as_dict(self) -> dict[str, float]:
        return asdict(self)
