"""Occupancy at flight altitude and clearance maps, on a metric grid and on the top camera's pixel grid.

What is an obstacle: every wall and every ``obstacle=True`` object whose vertical extent reaches the flight band
``[z_flight - band, z_flight + band]`` (a 0.4 m box does not block a drone at 1 m; a 0.75 m table does). The
arena boundary (the geofence) counts as an obstacle too. Distances are computed analytically from each cell
centre to each footprint (rectangles exactly, cylinders as circles), so thin walls never fall between cells and
inflation is an exact Minkowski sum with a disc of radius ``inflate_m`` (drone radius + margin).

Grid layout (both the metric grid and the image grid read like a map): row 0 is the +y edge, column 0 the -x
edge; ``origin_xy`` is the world (x, y) of the centre of cell (0, 0); ``world_to_cell`` and ``cell_to_world``
are exact inverses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from world.camera import PinholeCamera
from world.scene import Scene, SceneObject, Shape

DEFAULT_Z_FLIGHT = 1.0
DEFAULT_BAND = 0.3
DEFAULT_INFLATE_M = 0.25  # drone radius (~0.15 m incl. props) + 0.10 m margin


@dataclass(frozen=True)
class OccupancyGrid:
    """A metric occupancy grid at flight altitude.

    occupied: (H, W) bool, inflated obstacles + geofence. clearance_m: (H, W) float, distance (m) from the cell
    centre to the nearest obstacle surface or geofence edge, 0 inside obstacles (``occupied == clearance_m <=
    inflate_m``). origin_xy: world (x, y) of cell (0, 0)'s centre; rows go towards -y, columns towards +x.
    """

    occupied: np.ndarray
    clearance_m: np.ndarray
    origin_xy: tuple[float, float]
    resolution_m: float
    inflate_m: float
    z_flight: float

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape

    @property
    def free(self) -> np.ndarray:
        return ~self.occupied

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) or (2,) world (x, y) -> same-shaped integer (row, col) of the containing cell (may be outside)."""
        xy = np.asarray(xy, float)
        r = np.floor((self.origin_xy[1] - xy[..., 1]) / self.resolution_m + 0.5)
        c = np.floor((xy[..., 0] - self.origin_xy[0]) / self.resolution_m + 0.5)
        return np.stack([r, c], -1).astype(int)

    def cell_to_world(self, rc: np.ndarray) -> np.ndarray:
        """(N, 2) or (2,) (row, col), integer or fractional -> world (x, y) of that point (cell centres for ints)."""
        rc = np.asarray(rc, float)
        x = self.origin_xy[0] + rc[..., 1] * self.resolution_m
        y = self.origin_xy[1] - rc[..., 0] * self.resolution_m
        return np.stack([x, y], -1)

    def in_bounds(self, rc: np.ndarray) -> np.ndarray:
        rc = np.asarray(rc)
        return (rc[..., 0] >= 0) & (rc[..., 0] < self.shape[0]) & (rc[..., 1] >= 0) & (rc[..., 1] < self.shape[1])

    def is_free_xy(self, xy: np.ndarray) -> np.ndarray:
        """Whether world points are in free cells (outside the grid counts as occupied)."""
        rc = np.atleast_2d(self.world_to_cell(xy))
        ok = self.in_bounds(rc)
        out = np.zeros(len(rc), bool)
        out[ok] = self.free[rc[ok, 0], rc[ok, 1]]
        return out


# ---- geometry ---------------------------------------------------------------------------------------------
def footprint_distance(obj: SceneObject, xy: np.ndarray) -> np.ndarray:
    """Signed horizontal distance (m) from world points (N, 2) to the object's footprint (negative inside)."""
    d = np.asarray(xy, float) - np.array([obj.x, obj.y])
    if obj.shape is Shape.CYLINDER:
        return np.hypot(d[:, 0], d[:, 1]) - obj.size[0] / 2
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)
    qx = np.abs(d[:, 0] * c + d[:, 1] * s) - obj.size[0] / 2
    qy = np.abs(-d[:, 0] * s + d[:, 1] * c) - obj.size[1] / 2
    outside = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0))
    return outside + np.minimum(np.maximum(qx, qy), 0)


def band_obstacles(scene: Scene, z_flight: float = DEFAULT_Z_FLIGHT, band: float = DEFAULT_BAND) -> list[SceneObject]:
    """Walls and obstacle objects whose vertical extent overlaps [z_flight - band, z_flight + band]."""
    return scene.obstacles_in_band(z_flight - band, z_flight + band)


def clearance_at(scene: Scene, xy: np.ndarray, *, z_flight: float = DEFAULT_Z_FLIGHT, band: float = DEFAULT_BAND,
                 bounds: tuple[float, float, float, float] | None = None, chunk: int = 65536) -> np.ndarray:
    """Distance (m, >= 0) from world points (N, 2) to the nearest flight-band obstacle or geofence edge.

    ``bounds = (xmin, xmax, ymin, ymax)`` is the geofence (default: the scene's arena); points outside it get 0.
    """
    xy = np.atleast_2d(np.asarray(xy, float))
    a = scene.arena
    xmin, xmax, ymin, ymax = bounds if bounds is not None else (a.xmin, a.xmax, a.ymin, a.ymax)
    out = np.minimum.reduce([xy[:, 0] - xmin, xmax - xy[:, 0], xy[:, 1] - ymin, ymax - xy[:, 1]])
    out = np.maximum(out, 0.0)
    obstacles = band_obstacles(scene, z_flight, band)
    for i in range(0, len(xy), chunk):
        part = xy[i:i + chunk]
        for o in obstacles:
            out[i:i + chunk] = np.minimum(out[i:i + chunk], np.maximum(footprint_distance(o, part), 0.0))
    return out


# ---- the two grids ----------------------------------------------------------------------------------------
def occupancy_grid(scene: Scene, *, z_flight: float = DEFAULT_Z_FLIGHT, band: float = DEFAULT_BAND,
                   resolution_m: float = 0.05, inflate_m: float = DEFAULT_INFLATE_M,
                   bounds: tuple[float, float, float, float] | None = None) -> OccupancyGrid:
    """Metric occupancy grid of ``scene`` at ``z_flight`` over ``bounds`` (default: the arena rectangle)."""
    if resolution_m <= 0:
        raise ValueError(f"resolution_m must be > 0, got {resolution_m}")
    a = scene.arena
    xmin, xmax, ymin, ymax = bounds if bounds is not None else (a.xmin, a.xmax, a.ymin, a.ymax)
    if xmax <= xmin or ymax <= ymin:
        raise ValueError(f"empty bounds {bounds}; expected (xmin, xmax, ymin, ymax) with xmin < xmax, ymin < ymax")
    W = max(1, int(round((xmax - xmin) / resolution_m)))
    H = max(1, int(round((ymax - ymin) / resolution_m)))
    origin = (xmin + resolution_m / 2, ymax - resolution_m / 2)
    rr, cc = np.mgrid[0:H, 0:W]
    xy = np.stack([origin[0] + cc.ravel() * resolution_m, origin[1] - rr.ravel() * resolution_m], 1)
    clear = clearance_at(scene, xy, z_flight=z_flight, band=band, bounds=(xmin, xmax, ymin, ymax)).reshape(H, W)
    return OccupancyGrid(occupied=clear <= inflate_m, clearance_m=clear, origin_xy=origin,
                         resolution_m=resolution_m, inflate_m=inflate_m, z_flight=z_flight)


def floor_points(camera: PinholeCamera) -> np.ndarray:
    """(H, W, 3) world point on the floor (z = 0) seen through each pixel centre (NaN where the ray misses)."""
    rr, cc = np.mgrid[0:camera.height, 0:camera.width]
    px = np.stack([rr.ravel(), cc.ravel()], 1).astype(float)
    return camera.pixel_to_plane(px, 0.0).reshape(camera.height, camera.width, 3)


def image_clearance_m(scene: Scene, camera: PinholeCamera, *, z_flight: float = DEFAULT_Z_FLIGHT,
                      band: float = DEFAULT_BAND) -> np.ndarray:
    """(H, W) metric clearance of each pixel's floor point (see ``image_occupancy``); 0 where the ray misses."""
    pts = floor_points(camera).reshape(-1, 3)
    ok = np.isfinite(pts[:, 0])
    out = np.zeros(len(pts))
    out[ok] = clearance_at(scene, pts[ok, :2], z_flight=z_flight, band=band)
    return out.reshape(camera.height, camera.width)


def image_occupancy(scene: Scene, camera: PinholeCamera, *, z_flight: float = DEFAULT_Z_FLIGHT,
                    inflate_m: float = DEFAULT_INFLATE_M, band: float = DEFAULT_BAND) -> np.ndarray:
    """(H, W) bool occupancy on the top camera's pixel grid.

    A pixel is occupied when its floor point (``camera.pixel_to_plane(pixel, z=0)``, the paper's known-height
    projection) lies within ``inflate_m`` of a flight-band obstacle footprint, or within ``inflate_m`` of the
    geofence, or outside it. This is the map the top-view planner's pixel paths live in: a pixel path maps to the
    world through the same floor-plane projection.
    """
    return image_clearance_m(scene, camera, z_flight=z_flight, band=band) <= inflate_m


def clearance_px(occupied: np.ndarray) -> np.ndarray:
    """(H, W) float: Euclidean distance in pixels from each cell centre to the nearest occupied cell (0 on
    occupied cells). Cells of a grid with no occupied cell get ``hypot(H, W)`` (farther than anything)."""
    occupied = np.asarray(occupied, bool)
    if not occupied.any():
        return np.full(occupied.shape, float(math.hypot(*occupied.shape)))
    return ndimage.distance_transform_edt(~occupied).astype(float)
