"""The twin's calibration checkerboard: a printed board it can lay on its table when asked.

A real rig calibrates with a printed board moved by hand; the twin has the same board as a visual
only (no collisions) mocap body, so the experimenter channel can put it at any pose without
recompiling the model.

Board frame: origin at the centre of the printed face (= the centre of the inner-corner grid),
x along a row of inner corners (column index grows), y along a column (row index grows),
z out of the printed face. Square (0, 0), beyond the first inner corner, is black; square
(i, j) is black when i + j is even. With ``cols + rows`` odd the pattern has no symmetry, so a
detector's corner order can be made unique (``swim_hardware.calibration`` does that).

``BoardPlacement``: the board frame's pose in the table frame, metres and degrees,
R = Rz(yaw) Ry(pitch) Rx(roll). Lying flat on the table, face up: z = thickness, roll = pitch = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

BODY_NAME = "calib_board"
#: where an absent board waits: flat, just under the table top, hidden by the table plane
PARKED_Z = -0.05


@dataclass(frozen=True)
class BoardSpec:
    """A printed checkerboard: ``cols`` x ``rows`` inner corners, square side and white margin."""

    cols: int = 9
    rows: int = 6
    square: float = 0.030  # m
    margin: float = 0.020  # m of white around the squares
    thickness: float = 0.003  # m (foam board)

    def __post_init__(self) -> None:
        for key in ("cols", "rows"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 2:
                raise ValueError(f"BoardSpec.{key}: needs an integer >= 2 inner corners, got {v!r}")
        if (self.cols + self.rows) % 2 == 0:
            raise ValueError(f"BoardSpec: cols + rows must be odd (one even, one odd) so the corner order is "
                             f"unique, got {self.cols}x{self.rows}")
        for key, lo in (("square", 1e-3), ("margin", 0.0), ("thickness", 0.0)):
            v = getattr(self, key)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < lo:
                raise ValueError(f"BoardSpec.{key}: must be a finite number >= {lo} m, got {v!r}")

    @property
    def size(self) -> tuple[float, float]:
        """Outer width (along x) and height (along y) in metres, margin included."""
        return ((self.cols + 1) * self.square + 2 * self.margin, (self.rows + 1) * self.square + 2 * self.margin)


@dataclass(frozen=True)
class BoardPlacement:
    """Pose of the board frame in the table frame (metres, degrees)."""

    x: float
    y: float
    z: float
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0

    def __post_init__(self) -> None:
        for key in ("x", "y", "z", "roll", "pitch", "yaw"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"BoardPlacement.{key}: must be a finite number, got {v!r}")

    @classmethod
    def flat(cls, x: float, y: float, yaw: float, board: BoardSpec) -> "BoardPlacement":
        """Lying face up on the table."""
        return cls(x, y, board.thickness, 0.0, 0.0, yaw)

    @classmethod
    def from_list(cls, pose) -> "BoardPlacement":
        """From ``[x, y, z, roll, pitch, yaw]`` (the experimenter channel's JSON)."""
        if not isinstance(pose, (list, tuple)) or len(pose) != 6:
            raise ValueError(f"board pose: expected [x, y, z, roll, pitch, yaw], got {pose!r}")
        return cls(*pose)

    def as_list(self) -> list[float]:
        return [self.x, self.y, self.z, self.roll, self.pitch, self.yaw]

    def rotation(self) -> np.ndarray:
        """Board axes as columns in the table frame."""
        return rotation_rpy(self.roll, self.pitch, self.yaw)


def rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rz(yaw) @ Ry(pitch) @ Rx(roll), degrees."""
    r, p, y = (math.radians(a) for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def mat_to_quat(m: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z), as MuJoCo stores it."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(m, dtype=float).ravel())
    return q


def local_corners(board: BoardSpec) -> np.ndarray:
    """(rows*cols, 3) inner corners in the board frame, row by row (OpenCV's order)."""
    c = (np.arange(board.cols) - (board.cols - 1) / 2) * board.square
    r = (np.arange(board.rows) - (board.rows - 1) / 2) * board.square
    xx, yy = np.meshgrid(c, r)
    return np.column_stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)])


def corner_points(board: BoardSpec, placement: BoardPlacement) -> np.ndarray:
    """(N, 3) table-frame positions of the inner corners, row by row (OpenCV's order)."""
    return local_corners(board) @ placement.rotation().T + np.array([placement.x, placement.y, placement.z])


def _f(v: float) -> str:
    return f"{v:.9g}"


def board_assets() -> list[str]:
    """Matte materials of the print (no specular highlight washes out the black)."""
    return [
        '<material name="board_white" rgba="0.9 0.9 0.9 1" specular="0" shininess="0" reflectance="0"/>',
        '<material name="board_black" rgba="0.04 0.04 0.04 1" specular="0" shininess="0" reflectance="0"/>',
    ]


def board_xml(board: BoardSpec, placement: BoardPlacement | None = None, indent: str = "  ") -> str:
    """A mocap body of box geoms: a white plate with black squares whose tops are the printed face.

    The white plate's top is 0.1 mm below the printed face so the two never z-fight; the inner
    corners (vertices of black squares) lie exactly on the printed face. Visual only: contype =
    conaffinity = 0, group 1. ``placement=None`` parks the board under the table.
    """
    w, h = board.size
    t = max(board.thickness, 0.0004)
    if placement is None:
        pos, quat = np.array([0.0, 0.0, PARKED_Z]), np.array([1.0, 0.0, 0.0, 0.0])
    else:
        pos = np.array([placement.x, placement.y, placement.z])
        quat = mat_to_quat(placement.rotation())
    vis = 'contype="0" conaffinity="0" group="1"'
    lines = [f'<body name="{BODY_NAME}" mocap="true" pos="{" ".join(map(_f, pos))}" quat="{" ".join(map(_f, quat))}">',
             f'{indent}<geom name="board_plate" type="box" size="{_f(w / 2)} {_f(h / 2)} {_f((t - 0.0001) / 2)}" '
             f'pos="0 0 {_f(-0.0001 - (t - 0.0001) / 2)}" material="board_white" {vis}/>']
    s, sq_t = board.square, 0.0002
    for i in range(board.rows + 1):  # square rows (y)
        for j in range(board.cols + 1):  # square columns (x)
            if (i + j) % 2:
                continue
            cx = (j - (board.cols + 1) / 2 + 0.5) * s
            cy = (i - (board.rows + 1) / 2 + 0.5) * s
            lines.append(f'{indent}<geom name="board_sq{i}_{j}" type="box" size="{_f(s / 2)} {_f(s / 2)} {_f(sq_t / 2)}" '
                         f'pos="{_f(cx)} {_f(cy)} {_f(-sq_t / 2)}" material="board_black" {vis}/>')
    lines.append("</body>")
    return "\n".join(indent + ln for ln in lines)


def set_board_pose(model, data, placement: BoardPlacement | None, forward: bool = True) -> None:
    """Move the board (None: park it under the table); ``forward`` updates positions for rendering."""
    import mujoco

    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, BODY_NAME)
    if bid < 0:
        raise ValueError(f"model has no calibration board (body {BODY_NAME!r}): build it with "
                         "swim_twin.camera.insert_into_scene(..., board=...)")
    mid = int(model.body_mocapid[bid])
    if placement is None:
        data.mocap_pos[mid] = (0.0, 0.0, PARKED_Z)
        data.mocap_quat[mid] = (1.0, 0.0, 0.0, 0.0)
    else:
        data.mocap_pos[mid] = (placement.x, placement.y, placement.z)
        data.mocap_quat[mid] = mat_to_quat(placement.rotation())
    if forward:  # positions and the cameras' poses, nothing of the dynamics
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)


def parse_pose_request(payload: bytes | str | dict) -> BoardPlacement | None:
    """The experimenter channel's board request ``{"pose": [x, y, z, roll, pitch, yaw]}`` or
    ``{"pose": null}`` (take the board away); raises ValueError naming what is wrong."""
    import json

    if isinstance(payload, (bytes, str)):
        try:
            payload = json.loads(payload)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"board request: not JSON: {exc}") from None
    if not isinstance(payload, dict) or set(payload) != {"pose"}:
        raise ValueError(f'board request: expected {{"pose": [x, y, z, roll, pitch, yaw]}} or {{"pose": null}}, '
                         f"got {payload!r}")
    pose = payload["pose"]
    return None if pose is None else BoardPlacement.from_list(pose)
