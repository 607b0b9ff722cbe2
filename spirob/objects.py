"""MJCF for scene objects: prisms standing on the table, built from an ``ObjectSpec``.

Collision roles:
* the target collides with the robot only (contype 0, conaffinity 1 = the robot's bit);
* distractors are visual only (contype = conaffinity = 0): they never touch anything;
* an anchored object is a static body of the world (no joint), so contact cannot move it; an
  unanchored target slides on the table through x/y slide joints and a z hinge with damping.

MuJoCo collides convex shapes only, so the five-pointed star (pentagram) is a union of convex
pieces: the inner pentagon plus five tip triangles, each an extruded mesh prism. The hexagon is a
convex mesh prism, the rectangle a box, the cylinder a cylinder.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spirob.scene import ObjectSpec, Role, Shape, pentagram_outline

TARGET_CONTYPE = 0
TARGET_CONAFFINITY = 1  # matches the robot's contype bit


@dataclass(frozen=True)
class ObjectGeoms:
    """Names of the geoms that make up object ``index`` (several for the pentagram)."""

    index: int
    body: str
    geoms: tuple[str, ...]


def convex_pieces(shape: Shape, size: float, aspect: float = 0.6) -> list[np.ndarray]:
    """Footprint of a shape as convex polygons (each (N, 2), ccw) in the object frame."""
    shape = Shape(shape)
    if shape is Shape.PENTAGRAM:
        star = pentagram_outline(size)
        inner = star[1::2]
        pieces = [inner]
        for k in range(5):
            tip = star[2 * k]
            pieces.append(np.array([star[(2 * k - 1) % 10], tip, star[2 * k + 1]]))
        return pieces
    if shape is Shape.HEXAGONAL_PRISM:
        ang = np.arange(6) * (2 * math.pi / 6)
        return [np.stack([np.cos(ang), np.sin(ang)], axis=1) * size]
    raise ValueError(f"convex_pieces: {shape.value} is a MuJoCo primitive")


def _prism_vertices(poly: np.ndarray, height: float) -> str:
    pts = [(x, y, z) for z in (0.0, height) for x, y in poly]
    return " ".join(f"{c:.6g}" for p in pts for c in p)


def object_xml(
    obj: ObjectSpec,
    index: int,
    rgb: tuple[float, float, float],
    specular: float = 0.1,
    friction: float = 0.6,
    slide_damping: float = 2.0,
    spin_damping: float = 0.002,
    density: float = 600.0,
    indent: str = "    ",
) -> tuple[list[str], list[str], ObjectGeoms]:
    """(asset lines, worldbody lines, geom names) for object ``index``."""
    name = f"obj{index}"
    is_target = obj.role is Role.TARGET
    contype, conaff = (TARGET_CONTYPE, TARGET_CONAFFINITY) if is_target else (0, 0)
    mat = f"{name}_mat"
    assets = [f'<material name="{mat}" rgba="{rgb[0]:.6g} {rgb[1]:.6g} {rgb[2]:.6g} 1" specular="{specular:.6g}" shininess="0.1"/>']
    common = (
        f'material="{mat}" contype="{contype}" conaffinity="{conaff}" condim="3" '
        f'friction="{friction:.6g} 0.005 0.0001" density="{density:.6g}"'
    )
    h = obj.height
    geoms: list[str] = []
    lines = [f'<body name="{name}" pos="{obj.x:.6g} {obj.y:.6g} 0" euler="0 0 {obj.yaw:.6g}">']
    if not obj.anchored:
        lines += [
            f'{indent}<joint name="{name}_x" type="slide" axis="1 0 0" damping="{slide_damping:.6g}"/>',
            f'{indent}<joint name="{name}_y" type="slide" axis="0 1 0" damping="{slide_damping:.6g}"/>',
            f'{indent}<joint name="{name}_yaw" type="hinge" axis="0 0 1" damping="{spin_damping:.6g}"/>',
        ]
    if obj.shape is Shape.CYLINDER:
        geoms.append(name)
        lines.append(f'{indent}<geom name="{name}" type="cylinder" size="{obj.size:.6g} {h / 2:.6g}" pos="0 0 {h / 2:.6g}" {common}/>')
    elif obj.shape is Shape.RECTANGULAR_PRISM:
        theta = math.atan(obj.aspect)
        hx, hy = obj.size * math.cos(theta), obj.size * math.sin(theta)
        geoms.append(name)
        lines.append(f'{indent}<geom name="{name}" type="box" size="{hx:.6g} {hy:.6g} {h / 2:.6g}" pos="0 0 {h / 2:.6g}" {common}/>')
    else:
        for k, poly in enumerate(convex_pieces(obj.shape, obj.size, obj.aspect)):
            mesh = f"{name}_piece{k}"
            assets.append(f'<mesh name="{mesh}" vertex="{_prism_vertices(poly, h)}"/>')
            geoms.append(mesh)
            lines.append(f'{indent}<geom name="{mesh}" type="mesh" mesh="{mesh}" {common}/>')
    lines.append("</body>")
    return assets, lines, ObjectGeoms(index, name, tuple(geoms))
