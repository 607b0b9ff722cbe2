"""The fixed top-down camera: its look (``RenderStyle``) and the table <-> image projection.

Image frame: pixel origin at the top-left, u to the right, v down; normalised coordinates divide
by the image width/height, so (0, 0) is the top-left corner of the top-left pixel and (1, 1) the
bottom-right corner of the last one (a pixel (col, row) has its centre at ((col+.5)/W, (row+.5)/H)).

The camera looks straight down; image up is the base's forward direction (+x of the table frame)
and image right is the robot's right (-y), so "curl to the left" curls towards the image's left.
It is orthographic by default (a high, long-lens camera; heights do not shift points), and a
perspective camera of the same footprint can be chosen for a physical twin. The projection reads
the compiled camera pose from MuJoCo, so it always matches what is rendered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from spirob.model import RobotLook
from spirob.scene import COLOUR_RGB, Colour

RGB = tuple[float, float, float]


@dataclass(frozen=True)
class CameraSpec:
    """Where the top-down camera looks: a square table window centred at (centre_x, centre_y)."""

    centre_x: float = 0.175  # m, table frame
    centre_y: float = 0.0
    extent: float = 0.70  # m, side of the square the image covers at the table plane
    height: float = 1.5  # m above the table
    orthographic: bool = True
    roll_deg: float = 0.0  # rotation of the image about the optical axis (a twin's mounting error)

    def fovy_deg(self) -> float:
        """Perspective vertical field of view so that the table window spans the image."""
        return math.degrees(2 * math.atan(self.extent / 2 / self.height))


@dataclass(frozen=True)
class RenderStyle:
    """Everything about how a frame looks (not how the body moves); a twin overrides some of it."""

    camera: CameraSpec = field(default_factory=CameraSpec)
    table_rgb: RGB = (0.55, 0.55, 0.58)
    table_checker: bool = False  # plain matte table by default
    table_checker_rgb: RGB = (0.50, 0.50, 0.53)
    background_rgb: RGB = (0.10, 0.10, 0.12)  # outside the table (never visible by default)
    robot: RobotLook = field(default_factory=RobotLook)
    object_rgb: tuple[tuple[str, RGB], ...] = tuple((c.value, rgb) for c, rgb in COLOUR_RGB.items())
    object_specular: float = 0.1
    light_dir: tuple[float, float, float] = (0.25, 0.15, -1.0)
    light_diffuse: RGB = (0.75, 0.75, 0.75)
    ambient: RGB = (0.35, 0.35, 0.35)
    headlight: RGB = (0.0, 0.0, 0.0)
    noise_std: float = 0.0  # Gaussian pixel noise, in 0..255 units
    brightness: float = 1.0  # multiplies the whole image (a twin's exposure)
    seed: int = 0  # pixel-noise generator seed

    def colour(self, colour: Colour | str) -> RGB:
        key = Colour(colour).value
        for name, rgb in self.object_rgb:
            if name == key:
                return rgb
        raise ValueError(f"RenderStyle.object_rgb: no colour for {key!r}")

    def validate(self) -> "RenderStyle":
        if self.camera.extent <= 0 or self.camera.height <= 0:
            raise ValueError("RenderStyle.camera: extent and height must be > 0")
        if self.noise_std < 0:
            raise ValueError(f"RenderStyle.noise_std: must be >= 0, got {self.noise_std}")
        if self.brightness <= 0:
            raise ValueError(f"RenderStyle.brightness: must be > 0, got {self.brightness}")
        for c in Colour:
            self.colour(c)
        return self


def camera_axes(cam: CameraSpec) -> tuple[np.ndarray, np.ndarray]:
    """Image-right and image-up unit vectors in the table frame."""
    r = math.radians(cam.roll_deg)
    right0, up0 = np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    right = math.cos(r) * right0 + math.sin(r) * up0
    up = -math.sin(r) * right0 + math.cos(r) * up0
    return right, up


def camera_xml(cam: CameraSpec) -> str:
    right, up = camera_axes(cam)
    xy = " ".join(f"{v:.6g}" for v in (*right, *up))
    pos = f"{cam.centre_x:.6g} {cam.centre_y:.6g} {cam.height:.6g}"
    if cam.orthographic:
        return f'<camera name="top" mode="fixed" pos="{pos}" xyaxes="{xy}" projection="orthographic" fovy="{cam.extent:.6g}"/>'
    return f'<camera name="top" mode="fixed" pos="{pos}" xyaxes="{xy}" fovy="{cam.fovy_deg():.6g}"/>'


@dataclass(frozen=True)
class Projector:
    """Pinhole/orthographic projection of table points into normalised image coordinates.

    Built from the compiled camera (position, rotation, fovy, projection type), so it matches the
    renderer exactly. ``aspect`` = width / height of the image.
    """

    pos: np.ndarray  # (3,) camera position
    mat: np.ndarray  # (3, 3) camera axes as columns: x right, y up, z backwards
    fovy: float  # degrees (perspective) or metres (orthographic)
    orthographic: bool
    aspect: float = 1.0

    @classmethod
    def from_mujoco(cls, model, data, camera: str = "top", aspect: float = 1.0) -> "Projector":
        import mujoco

        cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cid < 0:
            raise ValueError(f"model has no camera named {camera!r}")
        return cls(
            pos=np.array(data.cam_xpos[cid], dtype=float),
            mat=np.array(data.cam_xmat[cid], dtype=float).reshape(3, 3),
            fovy=float(model.cam_fovy[cid]),
            orthographic=bool(model.cam_projection[cid]),
            aspect=aspect,
        )

    def project(self, points: np.ndarray, z: float | np.ndarray = 0.0) -> np.ndarray:
        """Table points (N, 2) (or (N, 3)) -> normalised image coords (N, 2), u right, v down."""
        pts = _as_points3(points, z)
        rel = (pts - self.pos) @ self.mat  # camera-frame coordinates
        if self.orthographic:
            half_h = self.fovy / 2
            x, y = rel[:, 0] / half_h, rel[:, 1] / half_h
        else:
            depth = -rel[:, 2]
            if np.any(depth <= 1e-9):
                raise ValueError("project: a point lies behind the camera")
            t = math.tan(math.radians(self.fovy) / 2)
            x, y = rel[:, 0] / (depth * t), rel[:, 1] / (depth * t)
        x = x / self.aspect
        return np.stack([0.5 + 0.5 * x, 0.5 - 0.5 * y], axis=1)

    def unproject(self, uv: np.ndarray, z: float = 0.0) -> np.ndarray:
        """Normalised image coords (N, 2) -> table points (N, 2) on the plane at height z."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        x = (uv[:, 0] - 0.5) * 2 * self.aspect
        y = (0.5 - uv[:, 1]) * 2
        if self.orthographic:
            half_h = self.fovy / 2
            origin = self.pos + np.outer(x * half_h, self.mat[:, 0]) + np.outer(y * half_h, self.mat[:, 1])
            direction = np.tile(-self.mat[:, 2], (len(uv), 1))
        else:
            t = math.tan(math.radians(self.fovy) / 2)
            direction = (np.outer(x * t, self.mat[:, 0]) + np.outer(y * t, self.mat[:, 1]) - self.mat[:, 2])
            origin = np.tile(self.pos, (len(uv), 1))
        if np.any(np.abs(direction[:, 2]) < 1e-12):
            raise ValueError("unproject: a ray is parallel to the table")
        s = (z - origin[:, 2]) / direction[:, 2]
        return (origin + direction * s[:, None])[:, :2]


def _as_points3(points: np.ndarray, z: float | np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=float)
    if pts.ndim == 1:
        pts = pts[None, :]
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise ValueError(f"project: points must have shape (N, 2) or (N, 3), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("project: points contain NaN or inf")
    if pts.shape[1] == 2:
        zz = np.broadcast_to(np.asarray(z, dtype=float), (pts.shape[0],))
        pts = np.column_stack([pts, zz])
    return pts
