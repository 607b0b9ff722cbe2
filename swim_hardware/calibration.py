"""One-time planar camera calibration (Zhang's method) and the image <-> table mapping.

Intrinsics (K, distortion) come from ``cv2.calibrateCamera`` over >= 10 views of a printed
checkerboard in varied poses (tilted boards are what make Zhang's method work); the table's pose
in the camera comes from ``cv2.solvePnP`` with the board lying flat at a known pose on the table.
The result is saved as YAML and gives ``pixel_to_table(uv, z)``: undistort, then intersect the
pixel's ray with the plane at height z. An overhead camera sees an object's *top*, so a centroid
must be unprojected at the object's known height, not at the table plane.

Board frame (the twin's printed board follows the same convention; nothing is shared): origin at the
centre of the printed face, x along a row of inner corners, y along a column, z out of the face;
corners row by row. Square (0, 0), beyond the first corner, is black. A pose is (x, y, z, roll,
pitch, yaw) of that frame in the table frame, metres and degrees, R = Rz(yaw) Ry(pitch) Rx(roll).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import numpy as np
import yaml

from swim_flow import safe_yaml
from swim_flow.errors import UserError

VERSION = 1
_UNDISTORT_CRITERIA = (3, 100, 1e-10)  # cv2.TERM_CRITERIA_COUNT + EPS


class CalibrationError(UserError, ValueError):
    """Calibration failed, or a calibration file is unusable; the message names file and key."""


# ----- the target -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Checkerboard:
    """A printed checkerboard: ``cols`` x ``rows`` inner corners, ``square`` metres apart."""

    cols: int = 9
    rows: int = 6
    square: float = 0.030

    def __post_init__(self) -> None:
        if self.cols < 2 or self.rows < 2:
            raise ValueError(f"board: needs at least 2x2 inner corners, got {self.cols}x{self.rows}")
        if (self.cols + self.rows) % 2 == 0:
            raise ValueError(f"board {self.cols}x{self.rows}: one side must have an even and the other an odd "
                             "number of inner corners, so that the corner order is unique")
        if not (math.isfinite(self.square) and self.square > 0):
            raise ValueError(f"board: square must be > 0 m, got {self.square}")

    @classmethod
    def parse(cls, text: str, square: float) -> "Checkerboard":
        """``"9x6"`` (inner corners, columns x rows)."""
        m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
        if not m:
            raise ValueError(f"board {text!r}: expected COLSxROWS inner corners, e.g. 9x6")
        return cls(int(m.group(1)), int(m.group(2)), float(square))

    @property
    def pattern(self) -> tuple[int, int]:
        return self.cols, self.rows

    def object_points(self) -> np.ndarray:
        """(N, 3) corners in the board frame (centred, z = 0), row by row."""
        c = (np.arange(self.cols) - (self.cols - 1) / 2) * self.square
        r = (np.arange(self.rows) - (self.rows - 1) / 2) * self.square
        xx, yy = np.meshgrid(c, r)
        return np.column_stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)])

    def describe(self) -> dict[str, Any]:
        return {"cols": self.cols, "rows": self.rows, "square_m": self.square}


class BoardPose(NamedTuple):
    """Pose of the board frame in the table frame (m, degrees)."""

    x: float
    y: float
    z: float
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0

    @classmethod
    def of(cls, pose: Any) -> "BoardPose":
        """From a BoardPose, anything with x..yaw attributes, or a 6-sequence."""
        if hasattr(pose, "yaw") and hasattr(pose, "x"):
            return cls(*(float(getattr(pose, k)) for k in cls._fields))
        vals = [float(v) for v in pose]
        if len(vals) != 6 or not all(math.isfinite(v) for v in vals):
            raise ValueError(f"board pose: expected 6 finite numbers x, y, z, roll, pitch, yaw, got {pose!r}")
        return cls(*vals)

    def rotation(self) -> np.ndarray:
        r, p, y = (math.radians(a) for a in (self.roll, self.pitch, self.yaw))
        rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
        ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
        rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
        return rz @ ry @ rx


def table_corners(board: Checkerboard, pose: Any) -> np.ndarray:
    """(N, 3) table-frame corners of the board at ``pose``, row by row."""
    p = BoardPose.of(pose)
    return board.object_points() @ p.rotation().T + np.array([p.x, p.y, p.z])


# ----- detection ------------------------------------------------------------------------------
def to_gray(image: np.ndarray) -> np.ndarray:
    import cv2

    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (1, 3, 4)):
        raise ValueError(f"image: expected HxW or HxWx3 uint8, got {img.dtype} {img.shape}")
    if img.ndim == 2:
        return img
    if img.shape[2] == 1:
        return img[..., 0]
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY if img.shape[2] == 3 else cv2.COLOR_RGBA2GRAY)


def detect_corners(image: np.ndarray, board: Checkerboard, flags: int | None = None) -> np.ndarray | None:
    """(N, 2) sub-pixel inner corners in the board's canonical order, or None if not found.

    ``findChessboardCornersSB`` may start from any corner; the canonical order is the one seen
    from the printed face (board x to y turns counter-clockwise on screen: u right, v down) whose
    first outer square is black.
    """
    import cv2

    gray = to_gray(image)
    ok, c = cv2.findChessboardCornersSB(gray, board.pattern, flags=cv2.CALIB_CB_ACCURACY if flags is None else flags)
    if not ok or c is None or len(c) != board.cols * board.rows:
        return None
    return canonical_order(gray, c.reshape(board.rows, board.cols, 2).astype(np.float64)).reshape(-1, 2)


def canonical_order(gray: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Re-order a (rows, cols, 2) corner grid: face-side handedness, black first outer square."""
    import cv2

    best, best_score = grid, -np.inf
    for g in (grid, grid[::-1], grid[:, ::-1], grid[::-1, ::-1]):
        dx, dy = g[0, 1] - g[0, 0], g[1, 0] - g[0, 0]
        if dx[0] * dy[1] - dx[1] * dy[0] >= 0:  # mirror image of the printed face
            continue
        dark = g[0, 0] - 0.5 * dx - 0.5 * dy  # centre of outer square (0, 0): black
        light = g[0, 0] - 0.5 * dx + 0.5 * dy  # its neighbour along the border: white
        sample = [float(cv2.getRectSubPix(gray, (3, 3), (float(p[0]), float(p[1]))).mean()) for p in (dark, light)]
        score = sample[1] - sample[0]
        if score > best_score:
            best, best_score = g, score
    return np.ascontiguousarray(best)


# ----- the calibration ------------------------------------------------------------------------
@dataclass
class Calibration:
    """Camera intrinsics, the table's pose in the camera, and how good they are."""

    image_size: tuple[int, int]  # width, height (px)
    camera_matrix: np.ndarray  # 3x3
    dist_coeffs: np.ndarray  # k1 k2 p1 p2 k3 (OpenCV's order; 4, 5, 8, 12 or 14 values)
    rvec: np.ndarray  # (3,) table frame in the camera: X_cam = R(rvec) X_table + tvec
    tvec: np.ndarray  # (3,) m
    homography: np.ndarray  # 3x3: table (x, y, 1) ~ H (u, v, 1), undistorted pixels (same K), z = 0
    rms_px: float  # reprojection RMS over the calibration views
    plane_error_mm: dict[str, Any]  # mean, max, points, source ("check views" or "table view")
    board: dict[str, Any]
    views: int
    created: str = field(default_factory=lambda: datetime.now(timezone.utc).isoformat(timespec="seconds"))
    version: int = VERSION

    # --- mapping ---
    @property
    def rotation(self) -> np.ndarray:
        import cv2

        return cv2.Rodrigues(np.asarray(self.rvec, dtype=float))[0]

    @property
    def camera_position(self) -> np.ndarray:
        """Optical centre in the table frame (m)."""
        return -self.rotation.T @ np.asarray(self.tvec, dtype=float)

    def undistort(self, uv_px: np.ndarray) -> np.ndarray:
        """Distorted pixels (N, 2) -> ideal normalised image coordinates (N, 2)."""
        import cv2

        uv = _points(uv_px, 2, "uv_px")
        out = cv2.undistortPoints(uv.reshape(-1, 1, 2), self.camera_matrix, self.dist_coeffs, None, None,
                                  criteria=_UNDISTORT_CRITERIA)
        return out.reshape(-1, 2)

    def pixel_to_table(self, uv_px: np.ndarray, z: float | np.ndarray = 0.0) -> np.ndarray:
        """Pixels (N, 2) (or one (2,)) -> table (x, y) where their rays meet the plane at height z."""
        single = np.ndim(uv_px) == 1
        xy = self.undistort(uv_px)
        r_t = self.rotation.T
        rays = np.column_stack([xy, np.ones(len(xy))]) @ r_t.T  # directions in the table frame
        origin = self.camera_position
        zz = np.broadcast_to(np.asarray(z, dtype=float), (len(xy),))
        if np.any(np.abs(rays[:, 2]) < 1e-9):
            raise ValueError("pixel_to_table: a pixel's ray is parallel to the table")
        s = (zz - origin[2]) / rays[:, 2]
        if np.any(s <= 0):
            raise ValueError("pixel_to_table: the plane lies behind the camera for some pixels")
        out = origin[:2] + rays[:, :2] * s[:, None]
        return out[0] if single else out

    def table_to_pixel(self, xyz: np.ndarray) -> np.ndarray:
        """Table points (N, 3) (or (N, 2) at z = 0; or one point) -> distorted pixels (N, 2)."""
        import cv2

        single = np.ndim(xyz) == 1
        p = np.asarray(xyz, dtype=float).reshape(-1, np.shape(xyz)[-1])
        if p.shape[1] == 2:
            p = np.column_stack([p, np.zeros(len(p))])
        p = _points(p, 3, "xyz")
        out, _ = cv2.projectPoints(p, np.asarray(self.rvec, float), np.asarray(self.tvec, float),
                                   self.camera_matrix, self.dist_coeffs)
        out = out.reshape(-1, 2)
        return out[0] if single else out

    # --- files ---
    def to_dict(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "created": self.created,
            "image_size": [int(v) for v in self.image_size],
            "camera_matrix": np.asarray(self.camera_matrix, float).tolist(),
            "dist_coeffs": np.asarray(self.dist_coeffs, float).ravel().tolist(),
            "table_pose": {"rvec": np.asarray(self.rvec, float).ravel().tolist(),
                           "tvec": np.asarray(self.tvec, float).ravel().tolist()},
            "homography_table_from_undistorted_px": np.asarray(self.homography, float).tolist(),
            "rms_px": float(self.rms_px),
            "plane_error_mm": dict(self.plane_error_mm),
            "board": dict(self.board),
            "views": int(self.views),
        }

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        header = ("# swim-flow planar camera calibration (swim-flow calibrate). Units: px, m;\n"
                  "# table_pose: X_cam = R(rvec) X_table + tvec.\n")
        path.write_text(header + yaml.safe_dump(self.to_dict(), sort_keys=False))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "Calibration":
        """Read a YAML calibration; errors name the file and the key."""
        path = Path(path)
        if not path.is_file():
            raise CalibrationError(f"{path}: no such calibration file")
        try:
            data = safe_yaml.load(path)  # UTF-8 only, alias bombs refused
        except safe_yaml.UserFileError as exc:
            raise CalibrationError(str(exc)) from None
        return _from_dict(data, str(path))


def _points(p: Any, n: int, what: str) -> np.ndarray:
    a = np.asarray(p, dtype=np.float64).reshape(-1, n)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what}: contains NaN or inf")
    return a


_KEYS = ("version", "created", "image_size", "camera_matrix", "dist_coeffs", "table_pose",
         "homography_table_from_undistorted_px", "rms_px", "plane_error_mm", "board", "views")


def _from_dict(data: Any, src: str) -> Calibration:
    def err(key: str, msg: str) -> CalibrationError:
        return CalibrationError(f"{src}: key '{key}': {msg}")

    if not isinstance(data, dict):
        raise CalibrationError(f"{src}: expected a mapping of calibration keys, got {type(data).__name__}")
    for k in data:
        if k not in _KEYS:
            raise err(str(k), f"unknown key (expected: {', '.join(_KEYS)})")
    for k in _KEYS:
        if k not in data:
            raise err(k, "missing")
    if data["version"] != VERSION:
        raise err("version", f"{data['version']!r} is not supported (this swim-flow reads version {VERSION})")

    def arr(key: str, value: Any, shapes: tuple[tuple[int, ...], ...]) -> np.ndarray:
        try:
            a = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise err(key, f"expected numbers, got {value!r}") from None
        if a.shape not in shapes:
            want = " or ".join("x".join(map(str, s)) for s in shapes)
            raise err(key, f"expected shape {want}, got {'x'.join(map(str, a.shape)) or 'a scalar'}")
        bad = np.argwhere(~np.isfinite(a))
        if len(bad):
            idx = "".join(f"[{i}]" for i in bad[0])
            raise err(f"{key}{idx}", f"not a finite number ({a[tuple(bad[0])]})")
        return a

    size = data["image_size"]
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) and v > 0 for v in size)):
        raise err("image_size", f"expected [width, height] in pixels, got {size!r}")
    k = arr("camera_matrix", data["camera_matrix"], ((3, 3),))
    if k[0, 0] <= 0 or k[1, 1] <= 0 or not np.allclose(k[2], [0, 0, 1]):
        raise err("camera_matrix", "not a camera matrix (fx, fy > 0 and last row 0 0 1)")
    dist = arr("dist_coeffs", data["dist_coeffs"], ((4,), (5,), (8,), (12,), (14,)))
    pose = data["table_pose"]
    if not isinstance(pose, dict) or set(pose) != {"rvec", "tvec"}:
        raise err("table_pose", f"expected a mapping with rvec and tvec, got {pose!r}")
    rvec = arr("table_pose.rvec", pose["rvec"], ((3,),))
    tvec = arr("table_pose.tvec", pose["tvec"], ((3,),))
    hom = arr("homography_table_from_undistorted_px", data["homography_table_from_undistorted_px"], ((3, 3),))
    rms = arr("rms_px", data["rms_px"], ((),))
    plane = data["plane_error_mm"]
    if not isinstance(plane, dict) or not {"mean", "max"} <= set(plane):
        raise err("plane_error_mm", f"expected a mapping with mean and max, got {plane!r}")
    for sub in ("mean", "max"):
        arr(f"plane_error_mm.{sub}", plane[sub], ((),))
    if not isinstance(data["board"], dict):
        raise err("board", f"expected a mapping, got {data['board']!r}")
    if not isinstance(data["views"], int) or data["views"] < 0:
        raise err("views", f"expected a count, got {data['views']!r}")
    return Calibration(tuple(size), k, dist, rvec, tvec, hom, float(rms), dict(plane), dict(data["board"]),
                       int(data["views"]), str(data["created"]), VERSION)


# ----- calibrating ----------------------------------------------------------------------------
def _is_pose(p: Any) -> bool:
    if hasattr(p, "yaw") and hasattr(p, "x"):
        return True
    return isinstance(p, (list, tuple)) and len(p) == 6 and all(isinstance(v, (int, float)) for v in p)


def calibrate(views: Sequence[np.ndarray], board: Checkerboard, table_view: Any, table_placement: Any,
              check_views: Sequence[tuple[np.ndarray, Any]] = (), fix_k3: bool = True,
              min_views: int = 10) -> Calibration:
    """Zhang calibration from board images, then the table pose from the board lying flat at a known
    pose (or several: ``table_view`` and ``table_placement`` may be equal-length lists, used jointly;
    two placements far apart pin the table plane's tilt far better than one).

    ``check_views``: (image, pose) pairs of further known flat placements; the plane error is
    measured on them (held out) when given, else on the table views' own corners.
    """
    tables = [table_view] if isinstance(table_view, np.ndarray) else list(table_view)
    placements = [table_placement] if _is_pose(table_placement) else list(table_placement)
    if len(tables) != len(placements) or not tables:
        raise CalibrationError(f"{len(tables)} table views but {len(placements)} table placements")
    detected = [detect_corners(img, board) for img in views]
    size = _image_size(list(views) + tables + [v for v, _ in check_views])
    missing = [i for i, c in enumerate(detected) if c is None]
    corners = [c for c in detected if c is not None]
    if len(corners) < min_views:
        raise CalibrationError(f"calibration needs >= {min_views} views with the whole {board.cols}x{board.rows} "
                               f"board detected, got {len(corners)} (not found in views {missing})")
    table_px = []
    for i, img in enumerate(tables):
        c = detect_corners(img, board)
        if c is None:
            raise CalibrationError(f"table view {i}: the flat board was not detected")
        table_px.append(c)
    checks = []
    for i, (img, pose) in enumerate(check_views):
        c = detect_corners(img, board)
        if c is None:
            raise CalibrationError(f"check view {i}: the board was not detected")
        checks.append((c, pose))
    return calibrate_corners(corners, size, board, table_px, placements, checks, fix_k3)


def _image_size(images: Sequence[np.ndarray]) -> tuple[int, int]:
    shapes = {tuple(np.shape(im)[:2]) for im in images}
    if len(shapes) != 1:
        raise CalibrationError(f"all views must have the same size, got {sorted(shapes)} (height, width)")
    h, w = shapes.pop()
    return w, h


def calibrate_corners(corners: Sequence[np.ndarray], image_size: tuple[int, int], board: Checkerboard,
                      table_corners_px: Any, table_placement: Any,
                      checks: Sequence[tuple[np.ndarray, Any]] = (), fix_k3: bool = True,
                      fix_aspect: bool = True) -> Calibration:
    """The maths of ``calibrate`` on already detected (canonically ordered) corners.

    ``table_corners_px`` / ``table_placement``: one (N, 2) array and one pose, or lists of them.
    ``fix_aspect``: square pixels (fx = fy), as webcam sensors have.
    """
    import cv2

    if isinstance(table_corners_px, np.ndarray) and table_corners_px.ndim == 2:
        table_corners_px = [table_corners_px]
    placements = [table_placement] if _is_pose(table_placement) else list(table_placement)
    if len(table_corners_px) != len(placements) or not placements:
        raise CalibrationError(f"{len(table_corners_px)} table views but {len(placements)} table placements")
    obj = board.object_points().astype(np.float32)
    img_pts = [np.asarray(c, np.float32).reshape(-1, 1, 2) for c in corners]
    flags = (cv2.CALIB_FIX_K3 if fix_k3 else 0) | (cv2.CALIB_FIX_ASPECT_RATIO if fix_aspect else 0)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    rms, k, dist, _, _ = cv2.calibrateCamera([obj] * len(img_pts), img_pts, tuple(image_size), np.eye(3), None,
                                             flags=flags, criteria=crit)
    dist = dist.ravel()
    pts3 = np.concatenate([table_corners(board, p) for p in placements])
    pts2 = np.concatenate([np.asarray(c, np.float64).reshape(-1, 2) for c in table_corners_px]).reshape(-1, 1, 2)
    ok, rvec, tvec = cv2.solvePnP(pts3, pts2, k, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError("table view: solvePnP found no table pose")
    rvec, tvec = cv2.solvePnPRefineLM(pts3, pts2, k, dist, rvec, tvec)
    rot = cv2.Rodrigues(rvec)[0]
    hom = np.linalg.inv(k @ np.column_stack([rot[:, 0], rot[:, 1], tvec.ravel()]))
    described = {**board.describe(), "table_poses": [[float(v) for v in BoardPose.of(p)] for p in placements]}
    cal = Calibration((int(image_size[0]), int(image_size[1])), k, dist, rvec.ravel(), tvec.ravel(),
                      hom / hom[2, 2], float(rms), {}, described, len(img_pts))
    known = checks if checks else list(zip(table_corners_px, placements))
    errs = []
    for px, pose in known:
        truth = table_corners(board, pose)
        got = cal.pixel_to_table(np.asarray(px, float).reshape(-1, 2), truth[:, 2])
        errs.append(np.linalg.norm(got - truth[:, :2], axis=1) * 1000)
    e = np.concatenate(errs)
    cal.plane_error_mm = {"mean": float(e.mean()), "max": float(e.max()), "points": int(e.size),
                          "source": "check views" if checks else "table views"}
    return cal
