"""From detections in the first camera frame to the virtual world's ``SceneSpec`` (SWIM, Sec. V).

Each detection's top-face outline is unprojected through the planar calibration at the object's
*top* height (an overhead camera sees tops: a 35 mm tall object 0.3 m off the optical axis of a
camera 1 m up shows its top ~10 mm away from its base), which puts it exactly over the footprint.
From that outline, in the table frame: the area centroid is the object's position, the shape
model's fit gives the yaw (symmetry-normalised, as ``segmentation.fit_shape``) and the
circumradius (from the area, so a star's blunted points do not shrink it), and a box's side ratio.
Predefined object models of the detected shape and colour are placed there, anchored, as in the
training scenes; the instruction (``parse_instruction``) names the target.

Heights: a height off by dh moves a position by about dh * r / H (r: distance from the camera's
nadir, H: camera height; up to 3 mm for the 25-40 mm objects 0.45 m out under a camera 1 m up).
By default (``object_height_m="parallax"``) each object's height is *measured* from that very
parallax: towards the camera's nadir, the blob of the top and its visible side faces ends at the
base's edge on the table, and unprojected at the true height the top outline ends there too
(``parallax_height``: the median over directions within 45 deg of the nadir's of the height where
the two outlines' support lines meet). The measurement is weighed against the object models'
``height_range_m`` by variance (an outline edge is good to ~0.5 px, i.e. to 0.5 px / (r / H) in
height): far out, where heights matter, it is measured; under the camera (or in an orthographic
view), where they do not, the middle of the range is used. Alternatively ``object_height_m`` is
the measured height of the object models: one number, a ``(colour, shape) -> height`` mapping, or
a function of the detection.

Refusals happen here, before any motion: no target or two targets in the image (``TargetError``),
an object cut off by the image border or lying outside the workspace (``WorkspaceError``).
Objects at most ``edge_tolerance_m`` over the workspace edge or onto the robot's clearance line
(estimation error of an object placed right at the limit) are moved back inside by that much and
logged.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from typing import Callable, Mapping, Protocol

import numpy as np

from swim_flow.errors import UserError

from spirob.instructions import parse_instruction
from spirob.scene import (
    DEFAULT_WORKSPACE,
    NOMINAL_BODY_LENGTH,
    ROBOT_CLEARANCE,
    SHAPE_NAMES,
    Colour,
    ObjectSpec,
    RobotSpec,
    Role,
    SceneSpec,
    Shape,
    Task,
    Workspace,
)

from .segmentation import Detection, fit_shape, polygon_area_centroid

log = logging.getLogger(__name__)

#: Heights of the object models, m: the sampler's range (``spirob.sampling.OBJECT_HEIGHT``).
HEIGHT_RANGE = (0.025, 0.040)
#: Middle of that range, m.
NOMINAL_OBJECT_HEIGHT = 0.0325
#: ``object_height_m`` value that measures each height from the side faces' parallax.
PARALLAX = "parallax"
#: Below this horizontal run of a pixel's ray per metre of height, heights are not measurable.
MIN_PARALLAX = 0.02
#: How far over a limit an estimate may lie and still be moved back inside, m.
EDGE_TOLERANCE = 0.005
#: Estimated sizes this far outside the workspace's size range are clamped into it (relative).
SIZE_TOLERANCE = 0.15

HeightSource = str | float | Mapping[tuple[Colour, Shape], float] | Callable[[Detection], float]


class PixelToTable(Protocol):
    """What the scene estimate needs of a calibration (``swim_hardware.calibration.Calibration``)."""

    def pixel_to_table(self, uv_px: np.ndarray, z: float | np.ndarray = 0.0) -> np.ndarray: ...


class SceneEstimateError(UserError, ValueError):
    """The frame cannot be turned into a scene; the message says why, before any motion."""


class TargetError(SceneEstimateError):
    """The instruction's target is missing from the image or is not unique."""


class WorkspaceError(SceneEstimateError):
    """An object lies outside the workspace, on the robot, or is cut off by the image border."""


_NUMBER = {2: "two", 3: "three", 4: "four", 5: "five"}


def _plural(shape: Shape) -> str:
    return SHAPE_NAMES[shape] + "s"


@dataclass(frozen=True)
class PlacedObject:
    """One detection mapped onto the table (before roles and workspace checks)."""

    detection: Detection
    x: float
    y: float
    yaw: float
    size: float
    aspect: float
    height: float
    outline: np.ndarray  # (N, 2) top-face outline in the table frame, m


def height_of(det: Detection, source: HeightSource, calibration: PixelToTable | None = None,
              height_range_m: tuple[float, float] = HEIGHT_RANGE) -> float:
    """The top height of a detection's object, m (see the module docstring for ``source``)."""
    if isinstance(source, str):
        if source != PARALLAX:
            raise SceneEstimateError(f"object_height_m: unknown method {source!r} (expected {PARALLAX!r}, "
                                     "a height in metres, a mapping or a function)")
        if calibration is None:
            raise SceneEstimateError("object_height_m: measuring heights from parallax needs the calibration")
        h = parallax_height(det, calibration, height_range_m)
        return float(np.mean(height_range_m)) if h is None else h
    if callable(source):
        h = source(det)
    elif isinstance(source, Mapping):
        key = (det.colour, det.shape)
        if key not in source:
            raise SceneEstimateError(f"object_height_m: no measured height for a {det.name} "
                                     f"(known: {', '.join(f'{c.value} {SHAPE_NAMES[s]}' for c, s in source)})")
        h = source[key]
    else:
        h = source
    if isinstance(h, bool) or not isinstance(h, (int, float)) or not math.isfinite(h) or not 0.0 <= h <= 0.3:
        raise SceneEstimateError(f"object_height_m: height of the {det.name} must be a number in [0, 0.3] m, got {h!r}")
    return float(h)


#: Localisation error of an outline's edge, px (measured: ~0.3-0.5 px on the twin's JPEG frames).
EDGE_NOISE_PX = 0.5
#: Half-angle of the cone of directions towards the nadir in which the base bounds the blob, deg.
_CONE_DEG = 45.0


def parallax_height(det: Detection, calibration: PixelToTable,
                    height_range_m: tuple[float, float] = HEIGHT_RANGE) -> float | None:
    """An object's top height from the parallax of its top against its base, m (module docstring).

    Unprojected at its true height the top outline *is* the footprint, so towards the nadir its
    support lines are the base's: those of the blob (top and sides) unprojected at z = 0. None if
    the detection has no blob of its own or the parallax is too small to measure.
    """
    if det.blob_contour is None:
        return None
    lo, hi = height_range_m
    probe = 0.1
    centre = np.asarray(det.centroid_px, dtype=float).reshape(1, 2)
    run = (calibration.pixel_to_table(centre, z=0.0)
           - calibration.pixel_to_table(centre, z=probe)).reshape(2) / probe  # horizontal, per metre of z
    if float(np.hypot(*run)) < MIN_PARALLAX:
        return None
    inward = -run / np.hypot(*run)  # towards the nadir
    ang = np.radians(np.linspace(-_CONE_DEG, _CONE_DEG, 2 * int(_CONE_DEG / 5) + 1))
    c, s = np.cos(ang), np.sin(ang)
    dirs = np.stack([c * inward[0] - s * inward[1], s * inward[0] + c * inward[1]], axis=1)  # (D, 2)
    base = (np.asarray(calibration.pixel_to_table(det.blob_contour, z=0.0)) @ dirs.T).max(axis=0)  # (D,)
    # a ray's point is linear in z: unproject the top outline twice, interpolate the rest
    top0 = np.asarray(calibration.pixel_to_table(det.contour, z=0.0))
    slope = (np.asarray(calibration.pixel_to_table(det.contour, z=probe)) - top0) / probe
    heights = np.linspace(0.0, 2.0 * hi, 81)
    top = ((top0[None] + heights[:, None, None] * slope[None]) @ dirs.T).max(axis=1)  # (H, D)
    # towards the nadir the top's support grows with h; where it meets the base's, h is the height
    crossings = []
    for j in range(len(dirs)):
        above = np.nonzero(top[:, j] >= base[j])[0]
        if len(above) == 0:
            crossings.append(heights[-1])
        elif above[0] == 0:
            crossings.append(0.0)
        else:
            k = int(above[0])
            t0, t1 = top[k - 1, j], top[k, j]
            crossings.append(heights[k - 1] + (heights[k] - heights[k - 1]) * (base[j] - t0) / (t1 - t0))
    measured = float(np.median(crossings))
    # weigh the measurement against the models' height range by their variances: an edge error
    # of EDGE_NOISE_PX is a height error of (pixel size) / (ray run per metre of height)
    px = np.asarray(calibration.pixel_to_table(np.vstack([centre, centre + [1.0, 0.0]]), z=0.0))
    sigma_m = EDGE_NOISE_PX * float(np.hypot(*(px[1] - px[0]))) / float(np.hypot(*run))
    sigma_0 = (hi - lo) / math.sqrt(12.0)
    w = sigma_0 ** 2 / (sigma_0 ** 2 + sigma_m ** 2)
    h = w * measured + (1.0 - w) * 0.5 * (lo + hi)
    return float(min(max(h, lo), hi))


def place(det: Detection, calibration: PixelToTable, height: float) -> PlacedObject:
    """Unproject a detection's top outline at ``height`` and fit its shape model in the table frame."""
    outline = np.asarray(calibration.pixel_to_table(np.asarray(det.contour, dtype=float), z=height), dtype=float)
    if outline.shape != (len(det.contour), 2) or not np.all(np.isfinite(outline)):
        raise SceneEstimateError(f"calibration: pixel_to_table returned {outline.shape} for {len(det.contour)} points")
    a_table, centre = polygon_area_centroid(outline)
    a_px = abs(polygon_area_centroid(np.asarray(det.contour, dtype=float))[0])
    # the outline polygon runs a fraction of a pixel inside the mask's edge: scale by pixel areas
    area = abs(a_table) * (det.area_px / a_px if a_px > 0 else 1.0)
    pose = fit_shape(outline, det.shape, area=area, centre=centre)
    return PlacedObject(det, float(centre[0]), float(centre[1]), pose.yaw, pose.size, pose.aspect, height, outline)


def estimate_scene(
    detections: list[Detection],
    calibration: PixelToTable,
    instruction: str,
    task: Task | str,
    object_height_m: HeightSource = PARALLAX,
    workspace: Workspace = DEFAULT_WORKSPACE,
    robot: RobotSpec | None = None,
    edge_tolerance_m: float = EDGE_TOLERANCE,
    condition_id: str = "",
    height_range_m: tuple[float, float] = HEIGHT_RANGE,
) -> SceneSpec:
    """The virtual scene: predefined object models at the estimated poses, roles from the
    instruction. ``robot``: the base pose and reset configuration the physical robot was reset to
    (default: straight at the origin). Raises ``TargetError`` / ``WorkspaceError`` /
    ``SceneEstimateError``; the result has passed ``SceneSpec.validate(workspace)``.
    """
    try:
        task = Task(task)
    except ValueError:
        raise SceneEstimateError(f"task: unknown value {task!r} (expected one of: "
                                 f"{', '.join(t.value for t in Task)})") from None
    if not isinstance(instruction, str) or not instruction.strip():
        raise SceneEstimateError("instruction: must be a non-empty string")
    robot = robot or RobotSpec()
    parsed = parse_instruction(instruction)
    wants_object = task in (Task.REACHING, Task.GRASPING)
    if parsed.task is Task.PACKING and wants_object:
        raise SceneEstimateError(f"instruction {instruction!r} names no object, but a {task.value} task needs one")
    if parsed.task in (Task.REACHING, Task.GRASPING) and not wants_object:
        raise SceneEstimateError(f"instruction {instruction!r} names an object, but the task is {task.value}")
    if wants_object and (parsed.colour is None or parsed.shape is None):
        missing = "colour" if parsed.colour is None else "shape"
        raise SceneEstimateError(f"instruction {instruction!r} names no {missing} for the target "
                                 f"(expected e.g. 'grasp the green hexagonal prism')")
    if task is Task.PACKING and parsed.direction is None:
        raise SceneEstimateError(f"instruction {instruction!r} gives no direction (left or right) to curl to")
    for det in detections:
        if not isinstance(det, Detection):
            raise SceneEstimateError(f"detections: expected segmentation.Detection items, got {type(det).__name__}")
        if det.touches_border:
            u, v = det.centroid_px
            raise WorkspaceError(f"a {det.name} at pixel ({u:.0f}, {v:.0f}) is cut off by the image border: "
                                 "its pose cannot be measured")
    placed = [place(d, calibration, height_of(d, object_height_m, calibration, height_range_m)) for d in detections]
    target = _pick_target(placed, parsed.colour, parsed.shape) if wants_object else None
    objects = []
    for k, p in enumerate(placed):
        role = Role.TARGET if k == target else Role.DISTRACTOR
        obj = ObjectSpec(shape=p.detection.shape, colour=p.detection.colour, x=p.x, y=p.y, yaw=p.yaw,
                         size=_size(p, workspace), height=p.height,
                         aspect=p.aspect if p.detection.shape is Shape.RECTANGULAR_PRISM else 0.6,
                         role=role, anchored=True)
        objects.append(_inside(obj, robot, workspace, edge_tolerance_m))
    spec = SceneSpec(task=task, instruction=instruction, robot=robot, objects=tuple(objects),
                     direction=parsed.direction if task is Task.PACKING else None, condition_id=condition_id)
    return spec.validate(workspace)


def _pick_target(placed: list[PlacedObject], colour: Colour, shape: Shape) -> int:
    """Index of the one detection matching the instruction's colour and shape."""
    name = f"{colour.value} {SHAPE_NAMES[shape]}"
    hits = [k for k, p in enumerate(placed) if p.detection.colour is colour and p.detection.shape is shape]
    if len(hits) == 1:
        return hits[0]
    if not hits:
        seen = ", ".join(p.detection.name for p in placed) or "no objects"
        raise TargetError(f"no {name} in the image (saw: {seen})")
    where = ", ".join(f"({placed[k].x:.3f}, {placed[k].y:.3f}) m" for k in hits)
    count = _NUMBER.get(len(hits), str(len(hits)))
    raise TargetError(f"{count} {colour.value} {_plural(shape)} in the image (at {where}): "
                      "the instruction does not say which to take")


def _size(p: PlacedObject, ws: Workspace) -> float:
    lo, hi = ws.min_size, ws.max_size
    if p.size < lo * (1 - SIZE_TOLERANCE) or p.size > hi * (1 + SIZE_TOLERANCE):
        raise WorkspaceError(f"the {p.detection.name} at ({p.x:.3f}, {p.y:.3f}) m measures {1000 * p.size:.1f} mm "
                             f"(circumradius), outside the object models' {1000 * lo:.0f}-{1000 * hi:.0f} mm")
    return float(min(max(p.size, lo), hi))


def _inside(obj: ObjectSpec, robot: RobotSpec, ws: Workspace, tol: float) -> ObjectSpec:
    """The object, moved back inside by at most ``tol`` if needed; refused if farther out."""
    c, s = math.cos(robot.base_yaw), math.sin(robot.base_yaw)
    dx, dy = obj.x - robot.base_x, obj.y - robot.base_y
    bx, by = c * dx + s * dy, -s * dx + c * dy  # base frame
    r = obj.size
    nx = min(max(bx, ws.x_min + r), ws.x_max - r)
    ny = min(max(by, ws.y_min + r), ws.y_max - r)
    if ws.x_min + r > ws.x_max - r or ws.y_min + r > ws.y_max - r or math.hypot(nx - bx, ny - by) > tol:
        raise WorkspaceError(f"the {obj.name} at ({obj.x:.3f}, {obj.y:.3f}) m lies outside the workspace "
                             f"(x {ws.x_min:.2f}..{ws.x_max:.2f}, y {ws.y_min:.2f}..{ws.y_max:.2f} m with its "
                             f"{1000 * r:.0f} mm radius): move it in and retake the frame")
    # the straight rest line from the base: keep its clearance
    px = min(max(nx, 0.0), NOMINAL_BODY_LENGTH)
    gap = math.hypot(nx - px, ny)
    need = r + ROBOT_CLEARANCE + 1e-4
    if gap < need:
        if need - gap > tol or gap < 1e-9:
            raise WorkspaceError(f"the {obj.name} at ({obj.x:.3f}, {obj.y:.3f}) m lies on the robot's rest line "
                                 f"({1000 * gap:.0f} mm from it, needs {1000 * (r + ROBOT_CLEARANCE):.0f} mm)")
        nx, ny = px + (nx - px) * need / gap, ny * need / gap
    if (nx, ny) == (bx, by):
        return obj
    x, y = robot.base_x + c * nx - s * ny, robot.base_y + s * nx + c * ny
    log.warning("moved the %s from (%.4f, %.4f) to (%.4f, %.4f) m: it was just over a workspace limit",
                obj.name, obj.x, obj.y, x, y)
    return replace(obj, x=float(x), y=float(y))


class ProjectorCalibration:
    """The exact camera of a nominal ``SpiRobEnv`` frame with the calibration's pixel convention.

    ``spirob.camera.Projector`` works in normalised coordinates (pixel centres at (i + 0.5) / W);
    a ``Calibration`` in OpenCV pixels (centres at integers). For SWIM runs on simulated frames.
    """

    def __init__(self, projector, width: int, height: int) -> None:
        self.projector, self.size = projector, np.array([float(width), float(height)])
        self.image_size = (int(width), int(height))

    @classmethod
    def from_env(cls, env) -> "ProjectorCalibration":
        return cls(env.projector, env.image_size, env.image_size)

    def pixel_to_table(self, uv_px: np.ndarray, z: float | np.ndarray = 0.0) -> np.ndarray:
        single = np.ndim(uv_px) == 1
        uv = (np.asarray(uv_px, dtype=float).reshape(-1, 2) + 0.5) / self.size
        if np.ndim(z) == 0:
            out = self.projector.unproject(uv, z=float(z))
        else:
            zz = np.broadcast_to(np.asarray(z, dtype=float), (len(uv),))
            out = np.vstack([self.projector.unproject(uv[i:i + 1], z=float(zz[i])) for i in range(len(uv))])
        return out[0] if single else out

    def table_to_pixel(self, xyz: np.ndarray) -> np.ndarray:
        single = np.ndim(xyz) == 1
        p = np.asarray(xyz, dtype=float).reshape(-1, np.shape(xyz)[-1])
        z = p[:, 2] if p.shape[1] == 3 else 0.0
        out = self.projector.project(p[:, :2], z=z) * self.size - 0.5
        return out[0] if single else out
