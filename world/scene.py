"""Scene model: the arena, its walls and the objects in it.

A scene is plain data (pydantic, JSON round-trips), shared by the renderers, occupancy, motion capture, the
planners' dataset builders and the scenario files. Geometry conventions (docs/architecture.md): SI units, world ENU with
z up, origin at the arena centre on the floor; an object's ``x, y`` is the centre of its footprint on the floor.
"""

from __future__ import annotations

import math
from enum import Enum

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class Shape(str, Enum):
    BOX = "box"
    CYLINDER = "cylinder"


class SceneObject(BaseModel):
    """One object. Boxes: ``size = (length along yaw, width, height)``; cylinders: ``(diameter, diameter, height)``."""

    model_config = ConfigDict(frozen=True)

    id: str = Field(description="unique within the scene, e.g. 'blue_box_0'")
    category: str = Field(description="catalogue key, e.g. 'blue_box' (see world.catalogue)")
    aliases: tuple[str, ...] = Field(default=(), description="names a person may use for it")
    shape: Shape = Shape.BOX
    x: float
    y: float
    yaw: float = 0.0
    size: tuple[float, float, float]
    z0: float = Field(default=0.0, description="height of the object's base above the floor")
    color: tuple[int, int, int] = (128, 128, 128)
    texture: str = Field(default="plain", description="plain | stripes | checker | noise | wood | label")
    obstacle: bool = True
    landing_site: bool = False
    tracked: bool = False

    @property
    def height(self) -> float:
        return self.size[2]

    @property
    def top(self) -> float:
        return self.z0 + self.size[2]

    @property
    def radius(self) -> float:
        """Radius of the smallest vertical cylinder that contains the footprint."""
        if self.shape is Shape.CYLINDER:
            return self.size[0] / 2
        return 0.5 * math.hypot(self.size[0], self.size[1])

    def covering_cylinders(self, max_circles: int = 4) -> list[tuple[float, float, float, float]]:
        """Vertical cylinders (cx, cy, r, h) whose union contains the object: the NMPC's obstacle model. A long box
        gets a row of up to ``max_circles`` circles along its length (a 1.2 x 0.35 m shelf: four of r = 0.23 m
        instead of one of r = 0.63 m, which would swallow the floor in front of it and everything standing there)."""
        length, width = max(self.size[0], self.size[1]), min(self.size[0], self.size[1])  # a cylinder: n = 1
        n = 1 if length < 1.5 * width else min(max_circles, math.ceil(length / width))
        if n == 1:
            return [(self.x, self.y, self.radius, self.top)]
        axis = self.yaw if self.size[0] >= self.size[1] else self.yaw + math.pi / 2
        ux, uy = math.cos(axis), math.sin(axis)
        seg = length / n
        r = math.hypot(seg / 2, width / 2)  # each circle holds one seg x width slice of the box
        offs = [(-length / 2 + seg * (i + 0.5)) for i in range(n)]
        return [(self.x + o * ux, self.y + o * uy, r, self.top) for o in offs]

    def footprint_polygon(self, n: int = 24) -> np.ndarray:
        """(K, 2) world (x, y) corners of the footprint; cylinders as an n-gon."""
        if self.shape is Shape.CYLINDER:
            a = np.linspace(0, 2 * math.pi, n, endpoint=False)
            return np.stack([self.x + self.radius * np.cos(a), self.y + self.radius * np.sin(a)], 1)
        hx, hy = self.size[0] / 2, self.size[1] / 2
        local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return local @ np.array([[c, s], [-s, c]]) + np.array([self.x, self.y])

    def contains_xy(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether world points ``xy`` (N, 2) lie inside the footprint grown by ``margin``."""
        xy = np.atleast_2d(np.asarray(xy, float))
        d = xy - np.array([self.x, self.y])
        if self.shape is Shape.CYLINDER:
            return np.hypot(d[:, 0], d[:, 1]) <= self.radius + margin
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        lx, ly = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
        return (np.abs(lx) <= self.size[0] / 2 + margin) & (np.abs(ly) <= self.size[1] / 2 + margin)


class Wall(BaseModel):
    """A straight wall segment from (x0, y0) to (x1, y1), standing on the floor."""

    model_config = ConfigDict(frozen=True)

    x0: float
    y0: float
    x1: float
    y1: float
    thickness: float = 0.1
    height: float = 2.5
    color: tuple[int, int, int] = (200, 196, 188)

    def as_box(self) -> SceneObject:
        """The wall as an obstacle box (used by occupancy and the renderers)."""
        length = math.hypot(self.x1 - self.x0, self.y1 - self.y0)
        return SceneObject(
            id="wall", category="wall", x=(self.x0 + self.x1) / 2, y=(self.y0 + self.y1) / 2,
            yaw=math.atan2(self.y1 - self.y0, self.x1 - self.x0),
            size=(length + self.thickness, self.thickness, self.height), color=self.color,
        )


class Arena(BaseModel):
    """The flyable volume: floor rectangle and ceiling. The geofence is this box shrunk by a margin."""

    model_config = ConfigDict(frozen=True)

    xmin: float = -1.5
    xmax: float = 1.5
    ymin: float = -1.5
    ymax: float = 1.5
    ceiling: float = 2.5

    @property
    def width(self) -> float:
        return self.xmax - self.xmin

    @property
    def depth(self) -> float:
        return self.ymax - self.ymin

    def contains_xy(self, x, y, margin: float = 0.0):
        """Whether (x, y) lies inside the arena shrunk by ``margin``; x and y may be arrays (then elementwise)."""
        inside = (np.greater_equal(x, self.xmin + margin) & np.less_equal(x, self.xmax - margin)
                  & np.greater_equal(y, self.ymin + margin) & np.less_equal(y, self.ymax - margin))
        return bool(inside) if np.ndim(inside) == 0 else inside


class Scene(BaseModel):
    """A whole scene. ``kind`` is 'house' (planner training) or 'arena' (the paper's flight arena)."""

    model_config = ConfigDict(frozen=True)

    kind: str = "arena"
    seed: int = 0
    arena: Arena = Arena()
    walls: tuple[Wall, ...] = ()
    objects: tuple[SceneObject, ...] = ()
    floor_material: str = Field(default="concrete", description="concrete | wood | tiles | carpet | mat")
    floor_color: tuple[int, int, int] = (150, 150, 145)
    wall_boundary: bool = Field(default=True, description="the arena edge is closed by walls/nets")

    def object(self, object_id: str) -> SceneObject:
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        raise KeyError(f"no object {object_id!r} in scene; known ids: {[o.id for o in self.objects]}")

    def by_category(self, category: str) -> list[SceneObject]:
        return [o for o in self.objects if o.category == category]

    def solid_boxes(self) -> list[SceneObject]:
        """Every solid thing as a SceneObject: walls first, then objects (renderers draw all of them)."""
        return [w.as_box() for w in self.walls] + list(self.objects)

    def obstacles_in_band(self, z_low: float, z_high: float) -> list[SceneObject]:
        """Obstacles (walls included) that reach into the height band [z_low, z_high]."""
        return [o for o in self.solid_boxes() if o.obstacle and o.top >= z_low and o.z0 <= z_high]

    def obstacle_cylinders(self, z_low: float = 0.0, z_high: float = 10.0) -> list[tuple[float, float, float, float]]:
        """Non-wall obstacles as vertical cylinders (cx, cy, r, h) covering them, the NMPC's obstacle model."""
        return [c for group in self.obstacle_cylinder_groups(z_low, z_high) for c in group]

    def wall_boxes(self) -> list[tuple[float, float, float, float, float, float]]:
        """Axis-aligned bounding boxes (x_min, y_min, z_min, x_max, y_max, z_max) of the walls (the plants'
        contact model)."""
        out = []
        for wall in self.walls:
            box = wall.as_box()
            poly = box.footprint_polygon()
            out.append((float(poly[:, 0].min()), float(poly[:, 1].min()), box.z0, float(poly[:, 0].max()),
                        float(poly[:, 1].max()), box.top))
        return out

    def obstacle_cylinder_groups(self, z_low: float = 0.0, z_high: float = 10.0
                                 ) -> list[list[tuple[float, float, float, float]]]:
        """``obstacle_cylinders`` grouped per object (``SceneObject.covering_cylinders``)."""
        return [o.covering_cylinders() for o in self.objects if o.obstacle and o.top >= z_low and o.z0 <= z_high]

    def with_objects(self, objects: list[SceneObject] | tuple[SceneObject, ...]) -> "Scene":
        return self.model_copy(update={"objects": tuple(objects)})
