"""The direct deployment's view: a live physical camera frame warped into the policy's training view.

The policy was trained on the nominal world's 256x256 *orthographic* top-down view
(``spirob.camera.CameraSpec``): a square table window centred at (0.175, 0) m, 0.70 m a side,
image up = +x, image right = -y. A physical webcam is perspective, distorted, tilted and off
centre. ``PolicyView`` sends every output pixel's table point (on the plane ``plane_z``) through
the calibration (``table_to_pixel``: pose, intrinsics and lens distortion) to the camera pixel
that sees it, once, and warps each live frame with one ``cv2.remap`` (bilinear), so the table
appears where and as large as it did in training.

Why the table plane (``plane_z = 0``): it is the one plane a planar calibration knows exactly
and what most of the view is. Anything above it is seen where its camera ray meets the table,
shifted away from the camera's nadir by ``z * r / (H - z)`` (``parallax_m``; r: distance from the
nadir, H: camera height). Measured for the twin's calibrated camera (1.0 m up over (0.175, -0.014)):
the straight robot's top surface shifts by <= 3.6 mm at its thick base and ~1.2 mm along the rest
(a policy pixel is 2.7 mm), a body coiled within 0.15 m of the nadir by <= 2.2 mm; object tops
at the workspace corners by 10-17 mm (25-40 mm tall), ~4-6 px: an object far out looks a little
farther out and larger than in training. ``plane_z`` of a few mm trades the body's shift against
the table's. Output pixels the camera does not see (``coverage`` < 1; the twin misses a sliver
of one window corner) repeat the nearest edge pixel.
"""

from __future__ import annotations

import math
from typing import Protocol

import cv2
import numpy as np

from spirob.camera import CameraSpec, camera_axes


class TableToPixel(Protocol):
    """What the view needs of a calibration (``swim_hardware.calibration.Calibration``)."""

    image_size: tuple[int, int]

    def table_to_pixel(self, xyz: np.ndarray) -> np.ndarray: ...


class PolicyView:
    """Precomputed warp of a calibrated camera's frames into the policy's nominal view."""

    def __init__(self, calibration: TableToPixel, size: int = 256, camera: CameraSpec | None = None,
                 plane_z: float = 0.0) -> None:
        if isinstance(size, bool) or not isinstance(size, int) or not 16 <= size <= 2048:
            raise ValueError(f"PolicyView: size must be an integer in [16, 2048], got {size!r}")
        if not isinstance(plane_z, (int, float)) or not math.isfinite(plane_z) or not -0.1 <= plane_z <= 0.2:
            raise ValueError(f"PolicyView: plane_z must be a height in [-0.1, 0.2] m, got {plane_z!r}")
        w, h = (int(v) for v in calibration.image_size)
        self.calibration, self.size, self.plane_z = calibration, size, float(plane_z)
        self.camera = camera or CameraSpec()
        self.source_size = (w, h)
        pts = self.table_points()
        src = np.asarray(calibration.table_to_pixel(np.column_stack([pts, np.full(len(pts), self.plane_z)])))
        mx = src[:, 0].reshape(size, size).astype(np.float32)
        my = src[:, 1].reshape(size, size).astype(np.float32)
        inside = (mx >= -0.5) & (mx <= w - 0.5) & (my >= -0.5) & (my <= h - 0.5)
        #: fraction of the policy view the camera sees (the rest repeats the nearest edge pixel)
        self.coverage = float(inside.mean())
        self._map1, self._map2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)

    def table_points(self) -> np.ndarray:
        """(size * size, 2) table points of the output pixels' centres, row by row."""
        n = self.size
        c = (np.arange(n) + 0.5) / n
        uu, vv = np.meshgrid(c, c)
        right, up = camera_axes(self.camera)
        ext = self.camera.extent
        xy = (np.array([self.camera.centre_x, self.camera.centre_y])
              + np.outer((uu.ravel() - 0.5) * ext, right[:2]) + np.outer((0.5 - vv.ravel()) * ext, up[:2]))
        return xy

    def __call__(self, frame_rgb: np.ndarray) -> np.ndarray:
        """(size, size, 3) uint8 view of one camera frame (RGB in, RGB out)."""
        if not isinstance(frame_rgb, np.ndarray) or frame_rgb.dtype != np.uint8 or frame_rgb.ndim != 3 \
                or frame_rgb.shape[2] != 3:
            got = (f"{frame_rgb.dtype} {frame_rgb.shape}" if isinstance(frame_rgb, np.ndarray)
                   else type(frame_rgb).__name__)
            raise ValueError(f"PolicyView: expected an HxWx3 uint8 RGB frame, got {got}")
        h, w = frame_rgb.shape[:2]
        if (w, h) != self.source_size:
            raise ValueError(f"PolicyView: frame is {w}x{h} but the calibration is for "
                             f"{self.source_size[0]}x{self.source_size[1]}")
        return cv2.remap(frame_rgb, self._map1, self._map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def parallax_m(self, xy: np.ndarray, z: float | np.ndarray) -> np.ndarray:
        """How far (m) a point at height z appears from its true (x, y) in this view (N,)."""
        from_pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        zz = np.broadcast_to(np.asarray(z, dtype=float), (len(from_pts),))
        px = np.asarray(self.calibration.table_to_pixel(np.column_stack([from_pts, zz])))
        if not hasattr(self.calibration, "pixel_to_table"):
            raise ValueError("parallax_m: the calibration has no pixel_to_table")
        seen = np.asarray(self.calibration.pixel_to_table(px, z=self.plane_z)).reshape(-1, 2)
        return np.linalg.norm(seen - from_pts, axis=1)
