"""Top-view diffusion planner: the fixed straight-down camera's RGB -> pixel path -> world waypoints.

World mapping: the paper's known-height projection, ``camera.pixel_to_plane(path_px, z=0)`` then lifted to
flight altitude. Its training samples are drawn by ``training.topview_samples``.
"""

from __future__ import annotations

import numpy as np

from planners.planner import DiffusionPlanner, PlannerInputError, PlanResult

Z_FLIGHT_M = 1.0


class TopViewPlanner(DiffusionPlanner):
    """``plan(image, start_px, goal_px)`` on the top camera's image; ``to_world`` maps its path to waypoints."""

    def plan_world(self, image, camera, start_xy, goal_xy, *, z_flight: float = Z_FLIGHT_M, **kw
                   ) -> tuple[PlanResult, np.ndarray]:
        """Plan between world (x, y) points seen by ``camera``: -> (result, (K, 3) waypoints, empty if failed)."""
        px, depth = camera.project(np.array([[*start_xy, 0.0], [*goal_xy, 0.0]], float))
        if not camera.in_image(px, depth).all():
            raise PlannerInputError(f"start {start_xy} or goal {goal_xy} is outside the top camera's view")
        res = self.plan(image, px[0], px[1], **kw)
        return res, (self.to_world(res.path_px, camera, z_flight=z_flight) if res.success else np.zeros((0, 3)))

    @staticmethod
    def to_world(path_px: np.ndarray, camera, *, z_flight: float = Z_FLIGHT_M, simplify_px: float = 0.0
                 ) -> np.ndarray:
        """(K, 2) pixel path -> (K', 3) world waypoints at ``z_flight`` through the floor-plane projection."""
        path = np.asarray(path_px, float)
        if simplify_px > 0 and len(path) > 2:
            path = simplify_polyline(path, simplify_px)
        pts = camera.pixel_to_plane(path, 0.0)
        pts[:, 2] = z_flight
        return pts


def simplify_polyline(points: np.ndarray, tol: float) -> np.ndarray:
    """Ramer-Douglas-Peucker: drop points closer than ``tol`` to the chord; keeps both ends."""
    pts = np.asarray(points, float)
    if len(pts) < 3:
        return pts
    a, b = pts[0], pts[-1]
    ab = b - a
    n = np.linalg.norm(ab)
    d = (np.abs(ab[0] * (pts[:, 1] - a[1]) - ab[1] * (pts[:, 0] - a[0])) / n if n > 0
         else np.linalg.norm(pts - a, axis=1))
    i = int(np.argmax(d))
    if d[i] <= tol:
        return np.stack([a, b])
    return np.concatenate([simplify_polyline(pts[:i + 1], tol)[:-1], simplify_polyline(pts[i:], tol)])
