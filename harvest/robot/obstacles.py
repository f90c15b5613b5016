"""The scene's obstacle shapes in the base frame (stem cylinders, truss spheres, the floor, boxes)
and the coal geometry :class:`~harvest.robot.collision.CollisionChecker` builds from each."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest_core.errors import InputError


@dataclass(frozen=True)
class Cylinder:
    """Finite cylinder in the base frame: centre [m], axis (unit), radius [m], length [m]."""

    center: tuple[float, float, float]
    axis: tuple[float, float, float]
    radius: float
    length: float
    name: str = "stem"


@dataclass(frozen=True)
class Sphere:
    center: tuple[float, float, float]
    radius: float
    name: str = "truss"


@dataclass(frozen=True)
class Floor:
    """Everything below ``height`` [m] (z in the base frame) is solid."""

    height: float
    name: str = "floor"


@dataclass(frozen=True)
class Box:
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    rotation: tuple = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    name: str = "box"


Obstacle = Cylinder | Sphere | Floor | Box


def _frame_z_to(direction: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is ``direction`` (unit)."""
    z = direction / np.linalg.norm(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def obstacle_geometry(ob: Obstacle) -> tuple[int, object, np.ndarray]:
    """(part group, coal geometry, placement 4x4 in the base frame) of one obstacle: group -2
    for the floor (a half-space), -1 for the others. Raises InputError on a shape it cannot
    build."""
    import coal

    if isinstance(ob, Cylinder):
        axis = np.asarray(ob.axis, float)
        if ob.radius <= 0 or ob.length <= 0 or np.linalg.norm(axis) < 1e-9:
            raise InputError(f"obstacle {ob.name}: cylinder needs a radius, a length and an axis")
        m = np.eye(4)
        m[:3, :3] = _frame_z_to(axis)
        m[:3, 3] = ob.center
        return -1, coal.Cylinder(ob.radius, ob.length), m
    if isinstance(ob, Sphere):
        m = np.eye(4)
        m[:3, 3] = ob.center
        return -1, coal.Sphere(ob.radius), m
    if isinstance(ob, Floor):
        return -2, coal.Halfspace(np.array([0.0, 0.0, 1.0]), float(ob.height)), np.eye(4)
    if isinstance(ob, Box):
        m = np.eye(4)
        m[:3, :3] = np.asarray(ob.rotation, float)
        m[:3, 3] = ob.center
        return -1, coal.Box(*map(float, ob.size)), m
    raise InputError(f"unknown obstacle type {type(ob).__name__}")
