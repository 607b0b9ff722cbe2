"""Scene specs: the simulator-free description of one task condition.

A ``SceneSpec`` is sampled for training/testing, produced by the image segmenter at deployment,
and consumed by the world builder. It holds only physical, measurable facts (poses in metres and
radians in the table frame, shapes, colours, sizes), never MuJoCo internals, so the same spec can
come from a sampler, a YAML file, or a camera.

Table frame: the table plane is z = 0, x forward from the robot base, y to the robot's left,
yaw counter-clockwise about +z. Lengths are metres.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from enum import Enum
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
import yaml

from swim_flow import safe_yaml
from swim_flow.errors import UserError

SPEC_VERSION = 1


class SceneSpecError(UserError, ValueError):
    """An invalid scene spec; ``field`` names the offending key path (e.g. ``objects[1].colour``)."""

    def __init__(self, problems: list[tuple[str, str]], title: str = "invalid scene spec"):
        self.problems = problems
        lines = [f"{path}: {message}" for path, message in problems]
        sep = " " if len(lines) == 1 else "\n  "  # one problem, one line
        super().__init__(f"{title}:{sep}" + sep.join(lines))

    @property
    def field(self) -> str:
        return self.problems[0][0]


class Task(str, Enum):
    PACKING = "packing"
    REACHING = "reaching"
    GRASPING = "grasping"


class Shape(str, Enum):
    CYLINDER = "cylinder"
    PENTAGRAM = "pentagram"  # a five-pointed star prism (non-convex)
    RECTANGULAR_PRISM = "rectangular_prism"
    HEXAGONAL_PRISM = "hexagonal_prism"


class Colour(str, Enum):
    RED = "red"
    GREEN = "green"
    BLUE = "blue"


class Role(str, Enum):
    TARGET = "target"
    DISTRACTOR = "distractor"


class Direction(str, Enum):
    LEFT = "left"  # curl towards +y of the base frame (counter-clockwise)
    RIGHT = "right"  # curl towards -y of the base frame (clockwise)


#: Nominal RGB (0..1) of each colour; the renderer and the HSV segmenter both use these.
COLOUR_RGB: dict[Colour, tuple[float, float, float]] = {
    Colour.RED: (0.85, 0.12, 0.10),
    Colour.GREEN: (0.12, 0.70, 0.20),
    Colour.BLUE: (0.12, 0.25, 0.85),
}

#: Human names used in instructions ("grasp the green hexagonal prism").
SHAPE_NAMES: dict[Shape, str] = {
    Shape.CYLINDER: "cylinder",
    Shape.PENTAGRAM: "pentagram",
    Shape.RECTANGULAR_PRISM: "rectangular prism",
    Shape.HEXAGONAL_PRISM: "hexagonal prism",
}


@dataclass(frozen=True)
class Workspace:
    """The reachable table area (base frame at the origin) and the limits a spec must respect."""

    # Matches the default SpiRobParams (body length 0.425 m, curl radii ~0.01..0.09 m) and the
    # default top-down camera window x in [-0.175, 0.525], y in [-0.35, 0.35] (spirob/README.md).
    x_min: float = -0.10
    x_max: float = 0.45
    y_min: float = -0.30
    y_max: float = 0.30
    min_size: float = 0.015  # smallest object circumradius, m
    max_size: float = 0.035  # largest object circumradius, m (wraps >= ~270 deg need R <~ 0.03)

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        return (
            self.x_min + margin <= x <= self.x_max - margin
            and self.y_min + margin <= y <= self.y_max - margin
        )


DEFAULT_WORKSPACE = Workspace()


@dataclass(frozen=True)
class ObjectSpec:
    """One rigid prism standing on the table.

    ``size`` is the circumradius of the footprint (for a rectangle: half its diagonal; the
    rectangle's side ratio is ``aspect`` = short/long side). ``height`` is the prism height.
    """

    shape: Shape
    colour: Colour
    x: float
    y: float
    yaw: float = 0.0
    size: float = 0.03
    height: float = 0.03
    aspect: float = 0.6
    role: Role = Role.DISTRACTOR
    anchored: bool = True

    @property
    def name(self) -> str:
        """The phrase instructions use: 'green hexagonal prism'."""
        return f"{self.colour.value} {SHAPE_NAMES[self.shape]}"

    def footprint(self) -> np.ndarray:
        """Outline polygon (N, 2) in the table frame, counter-clockwise; a circle is a 48-gon."""
        return footprint(self.shape, self.size, self.x, self.y, self.yaw, self.aspect)


def footprint(
    shape: Shape, size: float, x: float = 0.0, y: float = 0.0, yaw: float = 0.0, aspect: float = 0.6
) -> np.ndarray:
    """Outline of a shape's footprint in the table frame (N, 2), counter-clockwise."""
    shape = Shape(shape)
    if shape is Shape.CYLINDER:
        ang = np.linspace(0.0, 2 * math.pi, 48, endpoint=False)
        pts = np.stack([np.cos(ang), np.sin(ang)], axis=1) * size
    elif shape is Shape.HEXAGONAL_PRISM:
        ang = np.arange(6) * (2 * math.pi / 6)
        pts = np.stack([np.cos(ang), np.sin(ang)], axis=1) * size
    elif shape is Shape.PENTAGRAM:
        pts = pentagram_outline(size)
    else:
        theta = math.atan(aspect)
        hx, hy = size * math.cos(theta), size * math.sin(theta)
        pts = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    return pts @ rot.T + np.array([x, y])


#: Inner/outer radius ratio of the star; the standard regular pentagram's ratio is 0.382.
PENTAGRAM_INNER_RATIO = 0.45


def pentagram_outline(size: float) -> np.ndarray:
    """Ten vertices of a five-pointed star of outer radius ``size``, first tip on +x."""
    ang = np.arange(10) * (math.pi / 5)
    rad = np.where(np.arange(10) % 2 == 0, size, size * PENTAGRAM_INNER_RATIO)
    return np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1)


@dataclass(frozen=True)
class RobotSpec:
    """Where the base is bolted and how the body starts.

    ``reset_joints`` are the 24 hinge angles (rad, positive bends to the left) at reset; an empty
    tuple means straight. The physical robot is reset to the same configuration.
    """

    base_x: float = 0.0
    base_y: float = 0.0
    base_yaw: float = 0.0
    reset_joints: tuple[float, ...] = ()


@dataclass(frozen=True)
class SceneSpec:
    """A complete task condition: what the robot is asked and what it sees."""

    task: Task
    instruction: str
    robot: RobotSpec = field(default_factory=RobotSpec)
    objects: tuple[ObjectSpec, ...] = ()
    direction: Direction | None = None  # packing only
    condition_id: str = ""
    version: int = SPEC_VERSION

    # ----- derived ------------------------------------------------------------------------
    @property
    def target(self) -> ObjectSpec | None:
        for obj in self.objects:
            if obj.role is Role.TARGET:
                return obj
        return None

    @property
    def target_index(self) -> int | None:
        for i, obj in enumerate(self.objects):
            if obj.role is Role.TARGET:
                return i
        return None

    # ----- serialisation --------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        def plain(value: Any) -> Any:
            if isinstance(value, Enum):
                return value.value
            if isinstance(value, dict):
                return {k: plain(v) for k, v in value.items()}
            if isinstance(value, (list, tuple)):
                return [plain(v) for v in value]
            if isinstance(value, (np.floating, np.integer)):
                return value.item()
            return value

        return plain(asdict(self))

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], workspace: Workspace = DEFAULT_WORKSPACE) -> "SceneSpec":
        return _parse_spec(data, workspace)

    @classmethod
    def from_json(cls, text: str) -> "SceneSpec":
        return cls.from_dict(json.loads(text))

    @classmethod
    def load(cls, path: str | Path) -> "SceneSpec":
        """Read a spec from a .yaml/.yml/.json file; errors name the file and the field."""
        path = Path(path)
        try:  # UTF-8 text, valid YAML (JSON is YAML), no alias bomb
            data = safe_yaml.load(path)
        except safe_yaml.UserFileError as exc:
            where = f"{exc.file}:{exc.line}" if exc.line else exc.file
            raise SceneSpecError([(where, exc.detail)], title="cannot read scene spec") from None
        try:
            return cls.from_dict(data)
        except SceneSpecError as exc:
            raise SceneSpecError([(f"{path}: {p}", m) for p, m in exc.problems]) from None

    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.write_text(self.to_json() if path.suffix == ".json" else self.to_yaml())

    def validate(self, workspace: Workspace = DEFAULT_WORKSPACE) -> "SceneSpec":
        """Re-check a constructed spec (raises ``SceneSpecError``); returns self for chaining."""
        _parse_spec(self.to_dict(), workspace)
        return self

    def with_target_moved(self, turn: float, dx: float, dy: float) -> "SceneSpec":
        """The same scene with its target turned by ``turn`` rad about its centre and moved by
        (dx, dy) m, validated: a ``SceneSpecError`` if that puts it in the body or another object.
        Why: how narrow a grasp is in the target's pose is measured by replaying it on such scenes."""
        if turn == 0 and dx == 0 and dy == 0:
            return self
        i = self.target_index
        if i is None:
            raise ValueError(f"{self.condition_id}: the pose perturbation needs a target, the scene has none")
        t = self.objects[i]
        objects = list(self.objects)
        objects[i] = replace(t, x=t.x + dx, y=t.y + dy, yaw=t.yaw + turn)
        return replace(self, objects=tuple(objects)).validate()


# ----- parsing and validation ---------------------------------------------------------------

_ROBOT_KEYS = {"base_x", "base_y", "base_yaw", "reset_joints"}
_OBJECT_KEYS = {"shape", "colour", "x", "y", "yaw", "size", "height", "aspect", "role", "anchored"}
_SPEC_KEYS = {"task", "instruction", "robot", "objects", "direction", "condition_id", "version"}

#: Bodies closer than this to the robot's rest line (straight, from the base) overlap it, m.
ROBOT_CLEARANCE = 0.02
#: Nominal body length used for the overlap check (straight rest line); the model docs the real one.
NOMINAL_BODY_LENGTH = 0.425
#: Largest reset joint angle a spec may ask for: the default model's joint limit (25 degrees).
MAX_RESET_JOINT = math.radians(25.0)
MAX_INSTRUCTION_CHARS = 200


class _Problems:
    def __init__(self) -> None:
        self.items: list[tuple[str, str]] = []

    def add(self, path: str, message: str) -> None:
        self.items.append((path, message))

    def number(self, data: Mapping[str, Any], key: str, path: str, default: float | None = None) -> float:
        value = data.get(key, default)
        if value is None:
            self.add(f"{path}.{key}".lstrip("."), "is required")
            return float("nan")
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            self.add(f"{path}.{key}".lstrip("."), f"must be a number, got {value!r}")
            return float("nan")
        value = float(value)
        if not math.isfinite(value):
            self.add(f"{path}.{key}".lstrip("."), f"must be finite, got {value}")
        return value

    def enum(self, enum_type: type[Enum], value: Any, path: str) -> Any:
        try:
            return enum_type(value)
        except ValueError:
            allowed = ", ".join(e.value for e in enum_type)
            self.add(path, f"unknown value {value!r} (expected one of: {allowed})")
            return None

    def unknown_keys(self, data: Mapping[str, Any], allowed: Iterable[str], path: str) -> None:
        for key in data:
            if key not in allowed:
                self.add(f"{path}.{key}".lstrip("."), "unknown key")


def _parse_spec(data: Any, ws: Workspace) -> SceneSpec:
    p = _Problems()
    if not isinstance(data, Mapping):
        raise SceneSpecError([("<root>", f"must be a mapping, got {type(data).__name__}")])
    p.unknown_keys(data, _SPEC_KEYS, "")
    version = data.get("version", SPEC_VERSION)
    if version != SPEC_VERSION:
        p.add("version", f"unsupported spec version {version!r} (this code reads {SPEC_VERSION})")
    task = p.enum(Task, data.get("task"), "task")
    instruction = data.get("instruction")
    if not isinstance(instruction, str) or not instruction.strip():
        p.add("instruction", "must be a non-empty string")
        instruction = ""
    elif len(instruction) > MAX_INSTRUCTION_CHARS:
        p.add("instruction", f"is {len(instruction)} characters long (max {MAX_INSTRUCTION_CHARS})")

    robot_data = data.get("robot", {}) or {}
    if not isinstance(robot_data, Mapping):
        p.add("robot", "must be a mapping")
        robot_data = {}
    p.unknown_keys(robot_data, _ROBOT_KEYS, "robot")
    joints_raw = robot_data.get("reset_joints", ()) or ()
    joints: tuple[float, ...] = ()
    if not isinstance(joints_raw, (list, tuple)):
        p.add("robot.reset_joints", "must be a list of joint angles")
    else:
        vals = []
        for i, q in enumerate(joints_raw):
            if isinstance(q, bool) or not isinstance(q, (int, float)) or not math.isfinite(float(q)):
                p.add(f"robot.reset_joints[{i}]", f"must be a finite number, got {q!r}")
            elif abs(float(q)) > MAX_RESET_JOINT + 1e-9:
                p.add(f"robot.reset_joints[{i}]", f"{q} rad exceeds the {math.degrees(MAX_RESET_JOINT):.0f} degree joint range")
            vals.append(float(q) if isinstance(q, (int, float)) else float("nan"))
        joints = tuple(vals)
    robot = RobotSpec(
        base_x=p.number(robot_data, "base_x", "robot", 0.0),
        base_y=p.number(robot_data, "base_y", "robot", 0.0),
        base_yaw=p.number(robot_data, "base_yaw", "robot", 0.0),
        reset_joints=joints,
    )

    objects_raw = data.get("objects", ()) or ()
    objects: list[ObjectSpec] = []
    if not isinstance(objects_raw, (list, tuple)):
        p.add("objects", "must be a list")
        objects_raw = ()
    for i, od in enumerate(objects_raw):
        path = f"objects[{i}]"
        if not isinstance(od, Mapping):
            p.add(path, "must be a mapping")
            continue
        p.unknown_keys(od, _OBJECT_KEYS, path)
        shape = p.enum(Shape, od.get("shape"), f"{path}.shape")
        colour = p.enum(Colour, od.get("colour"), f"{path}.colour")
        role = p.enum(Role, od.get("role", "distractor"), f"{path}.role")
        anchored = od.get("anchored", True)
        if not isinstance(anchored, bool):
            p.add(f"{path}.anchored", f"must be true or false, got {anchored!r}")
        x = p.number(od, "x", path)
        y = p.number(od, "y", path)
        size = p.number(od, "size", path, 0.03)
        height = p.number(od, "height", path, 0.03)
        aspect = p.number(od, "aspect", path, 0.6)
        yaw = p.number(od, "yaw", path, 0.0)
        if math.isfinite(size) and not (ws.min_size <= size <= ws.max_size):
            p.add(f"{path}.size", f"{size} m is outside [{ws.min_size}, {ws.max_size}] m")
        if math.isfinite(height) and not (0.005 <= height <= 0.2):
            p.add(f"{path}.height", f"{height} m is outside [0.005, 0.2] m")
        if math.isfinite(aspect) and not (0.2 <= aspect <= 1.0):
            p.add(f"{path}.aspect", f"{aspect} is outside [0.2, 1.0]")
        if all(math.isfinite(v) for v in (x, y, size)) and None not in (shape, colour, role):
            # Workspace and overlap checks are in the base frame.
            bx, by = _to_base_frame(robot, x, y)
            if not ws.contains(bx, by, margin=size):
                p.add(f"{path}", f"object at ({x:.3f}, {y:.3f}) with size {size} lies outside the workspace")
            elif _overlaps_rest_line(bx, by, size):
                p.add(f"{path}", f"object at ({x:.3f}, {y:.3f}) overlaps the robot's rest configuration")
            objects.append(
                ObjectSpec(shape, colour, x, y, yaw, size, height, aspect, role, bool(anchored))
            )

    targets = [i for i, o in enumerate(objects) if o.role is Role.TARGET]
    direction = None
    if task in (Task.REACHING, Task.GRASPING) and len(targets) != 1:
        p.add("objects", f"a {task.value} scene needs exactly one target object, found {len(targets)}")
    if task is Task.PACKING:
        if targets:
            p.add("objects", "a packing scene has no target object")
        direction = p.enum(Direction, data.get("direction"), "direction")
    elif data.get("direction") is not None:
        p.add("direction", f"only packing scenes have a direction (task is {task.value if task else '?'})")
    cond = data.get("condition_id", "")
    if not isinstance(cond, str):
        p.add("condition_id", "must be a string")
        cond = str(cond)
    if p.items:
        raise SceneSpecError(p.items)
    return SceneSpec(task, instruction, robot, tuple(objects), direction, cond)


def _to_base_frame(robot: RobotSpec, x: float, y: float) -> tuple[float, float]:
    dx, dy = x - robot.base_x, y - robot.base_y
    c, s = math.cos(-robot.base_yaw), math.sin(-robot.base_yaw)
    return c * dx - s * dy, s * dx + c * dy


def _overlaps_rest_line(bx: float, by: float, size: float) -> bool:
    """Whether a footprint of circumradius ``size`` at base-frame (bx, by) touches the straight body."""
    px = min(max(bx, 0.0), NOMINAL_BODY_LENGTH)
    return math.hypot(bx - px, by) < size + ROBOT_CLEARANCE
