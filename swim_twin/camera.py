"""The physical twin's camera: a C920-class webcam over the twin's table, not the policy's camera.

The policy was trained on a nominal 256x256 orthographic top-down view (``spirob.camera``). The
twin's camera is what a real rig has instead: 640x480, perspective (f ~ 642 px), a lens with
radial/tangential distortion (public C920 calibrations: k1 ~ 0.06, k2 ~ -0.2), mounted about 1 cm
and 1-2 deg off the nominal overhead pose (Tobin et al. arXiv 1703.06907), its own exposure and
white balance, sensor noise, and (in the MJPEG server) JPEG compression and frame latency.

Pipeline per frame: MuJoCo pinhole render of a slightly larger canvas (no shadows, reflections
or MSAA, as ``spirob.env``), the lens's distortion by one precomputed ``cv2.remap`` (each output
pixel samples the pinhole image where the OpenCV distortion model says its ray comes from), then
exposure x white balance (a per-channel lookup table) and Gaussian noise.

Ground truth is OpenCV's model exactly: ``intrinsics(spec)`` (K, dist) and
``extrinsics(spec)`` (rvec, tvec of the table frame in the camera) make ``cv2.projectPoints``
land table points where they appear in ``TwinCamera.render``'s image, so a perfect calibration
would recover them.

Pose convention: ``position`` is the optical centre (table frame, m). ``rotation_deg`` = (roll,
pitch, yaw) offsets from looking straight down with image up = +x and image right = -y, about the
camera's own axes: roll about the optical axis (as ``spirob.camera.CameraSpec.roll_deg``), pitch
about the image's horizontal axis, yaw about its vertical axis; R = R_nominal Rx(pitch) Ry(yaw)
Rz(roll) in OpenCV camera axes (x right, y down, z forward).
"""

from __future__ import annotations

import math
import re
from collections import deque
from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping

import numpy as np

from swim_twin.board import BoardPlacement, BoardSpec, board_assets, board_xml

CAMERA_NAME = "twin_cam"
_UNDISTORT_CRITERIA = (3, 100, 1e-10)  # cv2.TERM_CRITERIA_COUNT + EPS, iterations, pixel error
#: OpenCV camera axes (right, down, forward) as columns in the table frame for the nominal view
_R_NOMINAL = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]).T


class CameraSpecError(ValueError):
    """An invalid twin camera spec; ``key`` names the field."""

    def __init__(self, key: str, msg: str) -> None:
        super().__init__(f"{key}: {msg}")
        self.key = key


@dataclass(frozen=True)
class TwinCameraSpec:
    """Everything about the twin's camera; defaults are frozen values inside the literature ranges."""

    width: int = 640
    height: int = 480
    focal_px: float = 642.0
    principal_point: tuple[float, float] = (322.6, 236.8)  # px, OpenCV convention (pixel centres at integers)
    distortion: tuple[float, float, float, float, float] = (0.06, -0.2, 0.0004, -0.0003, 0.0)  # k1 k2 p1 p2 k3
    position: tuple[float, float, float] = (0.183, -0.006, 1.0)  # optical centre, table frame, m
    rotation_deg: tuple[float, float, float] = (1.2, -1.5, 0.8)  # roll, pitch, yaw offsets
    exposure_gain: float = 0.93  # light / exposure, x
    white_balance: tuple[float, float, float] = (1.04, 1.0, 0.965)  # r, g, b gains
    noise_sigma: float = 2.0  # Gaussian sensor noise, 0..255 units
    jpeg_quality: int = 80
    latency_frames: int = 2
    fps: float = 30.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, list):
                object.__setattr__(self, f.name, tuple(v))
        _validate(self, "camera")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "camera") -> "TwinCameraSpec":
        """Build from a mapping (YAML); errors name ``where.key``."""
        if not isinstance(data, Mapping):
            raise CameraSpecError(where, f"expected a mapping, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        for k in data:
            if k not in known:
                raise CameraSpecError(f"{where}.{k}", f"unknown key (known: {', '.join(sorted(known))})")
        try:
            return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()})
        except CameraSpecError as exc:
            raise CameraSpecError(exc.key.replace("camera", where, 1), str(exc).split(": ", 1)[1]) from None

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


def _num(key: str, v: Any, lo: float | None = None, hi: float | None = None, lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CameraSpecError(key, f"must be a finite number, got {v!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise CameraSpecError(key, f"must be {'>' if lo_open else '>='} {lo}, got {v}")
    if hi is not None and v > hi:
        raise CameraSpecError(key, f"must be <= {hi}, got {v}")
    return float(v)


def _int(key: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise CameraSpecError(key, f"must be an integer, got {v!r}")
    if not lo <= v <= hi:
        raise CameraSpecError(key, f"must be in [{lo}, {hi}], got {v}")
    return v


def _vec(key: str, v: Any, n: int, **bounds) -> None:
    if not isinstance(v, tuple) or len(v) != n:
        raise CameraSpecError(key, f"expected a list of {n} numbers, got {v!r}")
    for i, x in enumerate(v):
        _num(f"{key}[{i}]", x, **bounds)


def _validate(s: TwinCameraSpec, w: str) -> None:
    _int(f"{w}.width", s.width, 16, 4096)
    _int(f"{w}.height", s.height, 16, 4096)
    _num(f"{w}.focal_px", s.focal_px, 1.0, None, lo_open=True)
    _vec(f"{w}.principal_point", s.principal_point, 2)
    cx, cy = s.principal_point
    if not (0 <= cx <= s.width - 1 and 0 <= cy <= s.height - 1):
        raise CameraSpecError(f"{w}.principal_point", f"({cx}, {cy}) lies outside the {s.width}x{s.height} image")
    _vec(f"{w}.distortion", s.distortion, 5, lo=-2.0, hi=2.0)
    _vec(f"{w}.position", s.position, 3)
    if s.position[2] <= 0.05:
        raise CameraSpecError(f"{w}.position[2]", f"the camera must be above the table (z > 0.05 m), got {s.position[2]}")
    _vec(f"{w}.rotation_deg", s.rotation_deg, 3, lo=-10.0, hi=10.0)
    _num(f"{w}.exposure_gain", s.exposure_gain, 0.0, 4.0, lo_open=True)
    _vec(f"{w}.white_balance", s.white_balance, 3, lo=0.01, hi=4.0)
    _num(f"{w}.noise_sigma", s.noise_sigma, 0.0, 64.0)
    _int(f"{w}.jpeg_quality", s.jpeg_quality, 1, 100)
    _int(f"{w}.latency_frames", s.latency_frames, 0, 30)
    _num(f"{w}.fps", s.fps, 0.0, 240.0, lo_open=True)


# ----- ground truth --------------------------------------------------------------------------
def intrinsics(spec: TwinCameraSpec) -> tuple[np.ndarray, np.ndarray]:
    """K (3x3) and dist (k1, k2, p1, p2, k3) of the output image, OpenCV's model."""
    cx, cy = spec.principal_point
    k = np.array([[spec.focal_px, 0.0, cx], [0.0, spec.focal_px, cy], [0.0, 0.0, 1.0]])
    return k, np.array(spec.distortion, dtype=float)


def camera_rotation(spec: TwinCameraSpec) -> np.ndarray:
    """OpenCV camera axes (x right, y down, z forward) as columns in the table frame."""
    roll, pitch, yaw = (math.radians(a) for a in spec.rotation_deg)
    c, s = math.cos, math.sin
    rx = np.array([[1, 0, 0], [0, c(pitch), -s(pitch)], [0, s(pitch), c(pitch)]])
    ry = np.array([[c(yaw), 0, s(yaw)], [0, 1, 0], [-s(yaw), 0, c(yaw)]])
    rz = np.array([[c(roll), -s(roll), 0], [s(roll), c(roll), 0], [0, 0, 1]])
    return _R_NOMINAL @ rx @ ry @ rz


def extrinsics(spec: TwinCameraSpec) -> tuple[np.ndarray, np.ndarray]:
    """rvec, tvec of the table frame in the camera: X_cam = R(rvec) X_table + tvec."""
    import cv2

    r_ct = camera_rotation(spec).T
    rvec, _ = cv2.Rodrigues(r_ct)
    return rvec.ravel(), -r_ct @ np.asarray(spec.position, dtype=float)


def _undistort_normalised(spec: TwinCameraSpec, uv: np.ndarray) -> np.ndarray:
    """Distorted output pixels (N, 2) -> ideal normalised coordinates (N, 2), iterated to 1e-10 px."""
    import cv2

    k, d = intrinsics(spec)
    out = cv2.undistortPoints(uv.reshape(-1, 1, 2).astype(np.float64), k, d, None, None,
                              criteria=_UNDISTORT_CRITERIA)
    return out.reshape(-1, 2)


@dataclass(frozen=True)
class Canvas:
    """The pinhole render behind the lens: larger than the output so distortion never samples off it."""

    width: int
    height: int
    focal_px: float

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.focal_px, 0.0, (self.width - 1) / 2],
                         [0.0, self.focal_px, (self.height - 1) / 2], [0.0, 0.0, 1.0]])

    @property
    def fovy_deg(self) -> float:
        return math.degrees(2 * math.atan(self.height / 2 / self.focal_px))


def canvas(spec: TwinCameraSpec) -> Canvas:
    """Smallest optical-axis-centred pinhole canvas (same focal length) covering every output ray."""
    w, h = spec.width, spec.height
    us, vs = np.arange(-1, w + 1, 4.0), np.arange(-1, h + 1, 4.0)
    edge = np.concatenate([np.column_stack([us, np.full_like(us, -1.0)]), np.column_stack([us, np.full_like(us, h)]),
                           np.column_stack([np.full_like(vs, -1.0), vs]), np.column_stack([np.full_like(vs, w), vs])])
    gu, gv = np.meshgrid(np.arange(0, w, 16.0), np.arange(0, h, 16.0))
    pts = np.concatenate([edge, np.column_stack([gu.ravel(), gv.ravel()])])
    xy = np.abs(_undistort_normalised(spec, pts)) * spec.focal_px
    half_w, half_h = float(xy[:, 0].max()), float(xy[:, 1].max())
    return Canvas(2 * math.ceil(half_w + 2), 2 * math.ceil(half_h + 2), spec.focal_px)


# ----- MJCF -----------------------------------------------------------------------------------
def camera_xml(spec: TwinCameraSpec) -> str:
    """``<camera name="twin_cam" .../>``: perspective, fovy from focal_px and the canvas height."""
    r = camera_rotation(spec)
    right, up = r[:, 0], -r[:, 1]  # MuJoCo camera: x right, y up, looking along -z
    xy = " ".join(f"{v:.9g}" for v in (*right, *up))
    pos = " ".join(f"{v:.9g}" for v in spec.position)
    return (f'<camera name="{CAMERA_NAME}" mode="fixed" pos="{pos}" xyaxes="{xy}" '
            f'fovy="{canvas(spec).fovy_deg:.12g}"/>')


DEFAULT_BOARD = BoardSpec()


def insert_into_scene(xml: str, spec: TwinCameraSpec, board: BoardPlacement | None = None,
                      board_spec: BoardSpec | None = DEFAULT_BOARD) -> str:
    """Add the twin camera (and the calibration board, parked unless ``board`` is given) to MJCF
    text from ``spirob.builder.scene_xml``; the offscreen buffer grows to the camera's canvas.

    ``board_spec=None`` leaves the board out entirely.
    """
    for tag in ("</worldbody>", "</asset>", "<global "):
        if xml.count(tag) != 1:
            raise ValueError(f"insert_into_scene: expected exactly one {tag!r} in the scene XML "
                             f"(made by spirob.builder.scene_xml), found {xml.count(tag)}")
    if f'name="{CAMERA_NAME}"' in xml:
        raise ValueError(f"insert_into_scene: the scene already has a camera named {CAMERA_NAME!r}")
    cv = canvas(spec)

    def _global(m: re.Match) -> str:
        attrs = dict(re.findall(r'(\w+)="([^"]*)"', m.group(0)))
        attrs["offwidth"] = str(max(cv.width, int(float(attrs.get("offwidth", 0)))))
        attrs["offheight"] = str(max(cv.height, int(float(attrs.get("offheight", 0)))))
        return "<global " + " ".join(f'{k}="{v}"' for k, v in attrs.items()) + "/>"

    xml = re.sub(r"<global [^>]*/>", _global, xml, count=1)
    world = f"    {camera_xml(spec)}\n"
    if board_spec is not None:
        xml = xml.replace("</asset>", "".join(f"    {a}\n" for a in board_assets()) + "  </asset>", 1)
        world += board_xml(board_spec, board, indent="  ") + "\n"
    return xml.replace("</worldbody>", world + "  </worldbody>", 1)


# ----- rendering ------------------------------------------------------------------------------
_MAPS: dict = {}


class TwinCamera:
    """Renders what the twin's camera sees: HxWx3 uint8 RGB, distorted, exposed, noisy.

    One instance per thread that owns the MuJoCo GL context (EGL contexts are per thread).
    """

    def __init__(self, model, spec: TwinCameraSpec, seed: int = 0, show_tendons: bool = False) -> None:
        import cv2
        import mujoco

        self.spec = spec
        cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
        if cid < 0:
            raise ValueError(f"model has no camera {CAMERA_NAME!r}: build the scene with swim_twin.camera.insert_into_scene")
        self.canvas = cv = canvas(spec)
        if abs(float(model.cam_fovy[cid]) - cv.fovy_deg) > 1e-6:
            raise ValueError(f"camera {CAMERA_NAME!r} has fovy {float(model.cam_fovy[cid]):.6g} deg but this spec needs "
                             f"{cv.fovy_deg:.6g} deg: the model was built with another TwinCameraSpec")
        gw, gh = model.vis.global_.offwidth, model.vis.global_.offheight
        if gw < cv.width or gh < cv.height:
            raise ValueError(f"offscreen buffer {gw}x{gh} is smaller than the camera canvas {cv.width}x{cv.height}: "
                             "build the scene with swim_twin.camera.insert_into_scene")
        self._renderer = mujoco.Renderer(model, cv.height, cv.width)
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
        self._option = mujoco.MjvOption()
        self._option.flags[mujoco.mjtVisFlag.mjVIS_TENDON] = show_tendons
        key = (spec, self.canvas.width, self.canvas.height)
        if key not in _MAPS:  # the lens maps depend on the spec only: one computation per process
            _MAPS[key] = self._maps(cv2)
        self._map1, self._map2 = _MAPS[key]
        gains = spec.exposure_gain * np.asarray(spec.white_balance, dtype=float)
        lut = np.clip(np.rint(np.arange(256)[:, None] * gains[None, :]), 0, 255).astype(np.uint8)
        self._lut = lut.reshape(256, 1, 3)
        self._rng = np.random.default_rng(seed)
        self._noise_table = rounded_gaussian_table(spec.noise_sigma)
        self._shape = (spec.height, spec.width, 3)

    def _maps(self, cv2) -> tuple[np.ndarray, np.ndarray]:
        spec = self.spec
        u, v = np.meshgrid(np.arange(spec.width, dtype=np.float64), np.arange(spec.height, dtype=np.float64))
        uv = np.column_stack([u.ravel(), v.ravel()])
        xy = _undistort_normalised(spec, uv)
        k, d = intrinsics(spec)
        back, _ = cv2.projectPoints(np.column_stack([xy, np.ones(len(xy))]), np.zeros(3), np.zeros(3), k, d)
        err = float(np.abs(back.reshape(-1, 2) - uv).max())
        if err > 1e-3:
            raise CameraSpecError("camera.distortion", f"the lens model does not invert over the image "
                                  f"(residual {err:.3g} px): distortion too strong for {spec.width}x{spec.height}")
        src = xy @ self.canvas.matrix[:2, :2].T + self.canvas.matrix[:2, 2]
        mx = src[:, 0].reshape(spec.height, spec.width).astype(np.float32)
        my = src[:, 1].reshape(spec.height, spec.width).astype(np.float32)
        return cv2.convertMaps(mx, my, cv2.CV_16SC2)

    @property
    def camera_matrix(self) -> np.ndarray:
        return intrinsics(self.spec)[0]

    @property
    def dist_coeffs(self) -> np.ndarray:
        return intrinsics(self.spec)[1]

    def render_pinhole(self, data) -> np.ndarray:
        """The undistorted canvas (for tests and debugging)."""
        self._renderer.update_scene(data, camera=CAMERA_NAME, scene_option=self._option)
        return self._renderer.render()

    def render(self, data) -> np.ndarray:
        """(height, width, 3) uint8 RGB of the current state."""
        import cv2

        img = cv2.remap(self.render_pinhole(data), self._map1, self._map2, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        img = cv2.LUT(img, self._lut)
        if self.spec.noise_sigma <= 0:
            return img
        # the image is integer, so round(img + n) = img + round(n): draw round(N(0, sigma)) directly
        u = self._rng.integers(0, 65536, img.size, dtype=np.uint16)
        noise = np.take(self._noise_table, u).reshape(self._shape)
        return cv2.add(img, noise, dtype=cv2.CV_8U)  # saturates at 0 and 255

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> "TwinCamera":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def rounded_gaussian_table(sigma: float) -> np.ndarray:
    """int16[65536]: inverse CDF of round(N(0, sigma)), indexed by a uniform 16-bit draw.

    Costs a third of ``standard_normal`` per pixel; probabilities are exact to 1/65536.
    """
    if sigma <= 0:
        return np.zeros(65536, np.int16)
    kmax = int(math.ceil(8 * sigma)) + 1
    ks = np.arange(-kmax, kmax + 1)
    cdf = np.array([0.5 * (1 + math.erf((k + 0.5) / (sigma * math.sqrt(2)))) for k in ks])
    p = (np.arange(65536) + 0.5) / 65536
    return ks[np.minimum(np.searchsorted(cdf, p), len(ks) - 1)].astype(np.int16)


class FrameDelay:
    """A camera's pipeline latency: ``push`` a new frame, get the one ``frames`` pushes ago.

    Until the line has filled, the oldest frame is returned (a camera that just started shows its
    first frame a little longer).
    """

    def __init__(self, frames: int) -> None:
        if isinstance(frames, bool) or not isinstance(frames, int) or frames < 0:
            raise ValueError(f"FrameDelay: frames must be an integer >= 0, got {frames!r}")
        self._q: deque = deque(maxlen=frames + 1)

    def push(self, frame: np.ndarray) -> np.ndarray:
        self._q.append(frame)
        return self._q[0]
