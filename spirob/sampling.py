"""Seeded condition samplers for packing, reaching and grasping with disjoint train/test splits.

A *condition* is one ``SceneSpec``. ``sample_conditions(task, split, n=None, seed=0)`` returns the
paper's default counts (train 18 / 32 / 148, test 50 / 50 / 100 for packing / reaching /
grasping) with stable ids like ``grasping-train-0007``.

Disjointness is by construction, independent of counts and seeds: every candidate condition has
a low-dimensional *key* (packing: direction, total reset bend, where the bend sits, S-shape
amplitude; reaching/grasping: target shape, colour and a 1.5 cm cell of its position), the key
is quantised into a cell, and a fixed hash of the cell assigns it to train or test. A sampler
draws candidates from its own seeded stream and keeps only those whose cell belongs to its
split, so no test condition shares a cell with any train condition (of any seed or size).

Regions (base frame: base at the origin pointing +x, left = +y; lengths as fractions of the
default model's body length L, ``spirob.model.SpiRobParams``) are named constants below so they
can be tuned once the experts exist. Every returned spec has passed ``SceneSpec.validate()``.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace

import numpy as np

from spirob.instructions import Phrasing, make_instruction
from spirob.scene import (
    DEFAULT_WORKSPACE,
    Colour,
    Direction,
    ObjectSpec,
    RobotSpec,
    Role,
    SceneSpec,
    SceneSpecError,
    Shape,
    Task,
)
from spirob.state import BodyState

SPLITS = ("train", "test")

#: The paper's condition counts (Table "Simulation demonstration and evaluation dataset", Sec. V-B).
DEFAULT_COUNTS: dict[tuple[Task, str], int] = {
    (Task.PACKING, "train"): 18,
    (Task.REACHING, "train"): 32,
    (Task.GRASPING, "train"): 148,
    (Task.PACKING, "test"): 50,
    (Task.REACHING, "test"): 50,
    (Task.GRASPING, "test"): 100,
}

N_JOINTS = 24

# ----- body geometry ------------------------------------------------------------------------
def nominal_links() -> tuple[np.ndarray, np.ndarray]:
    """Link lengths and half-widths of the default simulated SpiRob (``spirob.model``)."""
    from spirob.model import SpiRobParams  # numpy-only module; no MuJoCo import

    p = SpiRobParams()
    return p.link_lengths(), p.link_widths() / 2.0


def body_length() -> float:
    """Arc length of the default body, m (regions below scale with it)."""
    return float(nominal_links()[0].sum())


def body_from_joints(
    joint_angles: np.ndarray | tuple[float, ...],
    lengths: np.ndarray | None = None,
    half_widths: np.ndarray | None = None,
    base: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> BodyState:
    """Forward kinematics of the planar chain: joint i sits at the start of link i+1.

    The first link leaves the base along ``base`` yaw; a body with J joints has J+1 links.
    """
    q = np.asarray(joint_angles, dtype=float)
    if lengths is None or half_widths is None:
        lengths, half_widths = nominal_links()
    if len(lengths) != len(q) + 1:
        raise ValueError(f"lengths: {len(lengths)} links do not match {len(q)} joints (need J+1)")
    headings = base[2] + np.concatenate([[0.0], np.cumsum(q)])
    steps = np.stack([np.cos(headings), np.sin(headings)], axis=1) * np.asarray(lengths)[:, None]
    backbone = np.vstack([[base[:2]], np.asarray(base[:2]) + np.cumsum(steps, axis=0)])
    return BodyState(backbone=backbone, link_half_widths=np.asarray(half_widths, float), joint_angles=q)


# ----- regions and sampling constants ------------------------------------------------------
@dataclass(frozen=True)
class PackingRegion:
    """Initial configurations (u_i = i/23, J = 24 joints).

    q_i = bend * w_i + 2 * s_shape * sin(2 pi u_i) / sum|sin|, w_i = exp(skew (u_i - 1/2)) / sum.
    ``bend`` is the total reset bend (either sign, so some conditions start bent *against* the
    instructed direction); ``skew`` moves it towards the tip (> 0) or the base (< 0); ``s_shape``
    is the heading swing of an added S-shaped component. The limits keep the start a gentle,
    plausible rest pose (|q_i| <= max_joint, total bend <= 90 deg), far from the full turn the
    packing check demands.
    """

    bend_deg: tuple[float, float] = (-90.0, 90.0)
    skew: tuple[float, float] = (-1.5, 1.5)
    s_shape_deg: tuple[float, float] = (-30.0, 30.0)
    max_joint_deg: float = 12.0
    cell: tuple[float, float] = (10.0, 2.5)  # split-key quantisation of (bend, moment), deg


@dataclass(frozen=True)
class GraspRegion:
    """Grasp targets where the tip-first curl closes around them (polar about the base).

    A one-tendon curl rolls the body up from the tip; the centre of its innermost loop (the
    "eye") travels from about (0.27, 0.14) m at 10 % torque to (0.13, 0.13) m at 30 %. A target
    wraps when the eye passes over it while the loop is still larger than the target. Sampled:
    bearing 10..32 deg on either side (left tendon for +y, right for -y), circumradius 15..24 mm,
    and a 25 mm range band whose centre moves in with size (``range_bounds``): 0.292..0.317 m at
    15 mm, 0.284..0.309 at 18, 0.276..0.301 at 21, 0.267..0.292 m at 24 mm (envelope
    0.264..0.319 m = 0.62..0.75 L). Larger targets do not fit in
    the 25-degree-limited distal loops (a 30 mm cylinder never got past ~215 deg).

    Measured per shape (grasping expert, 40 rollouts per cell, bearing 20 deg): pentagrams wrap
    in about the same size-dependent band as cylinders (15 mm at 0.30..0.34 m, 19 mm at
    0.26..0.30, 24 mm at 0.26..0.28) but the best wraps stop at ~275..280 deg measured (the
    loop rides on the star's points; visually an honest ~280 deg wrap), so only part of each
    band passes; rectangular prisms (aspect 0.8) reach 250..313 deg with few passes in the band.
    See docs/tasks.md for the per-shape expert figures.
    """

    range_frac: tuple[float, float] = (0.62, 0.75)  # envelope over all sizes (see range_bounds)
    bearing_deg: tuple[float, float] = (10.0, 32.0)
    size: tuple[float, float] = (0.015, 0.024)
    #: The wrappable range shrinks with target size: the distal body beyond the first contact
    #: must be long enough to go ~290 deg round it. Measured by the grasping expert's profile
    #: search (8 profiles per cell, cylinders, bearing 10/20/30 deg): 15 mm wraps at 0.29..0.32 m,
    #: 18 mm at 0.28..0.31, 21 mm at 0.27..0.30, 24 mm at 0.27..0.28 m; nearer targets stop at
    #: 230..290 deg (the tip hooks their near face), farther ones at ~370 deg score but < 3 contacts.
    range_centre_frac: float = 0.718  # band centre at size[0], fraction of L
    range_slope_frac: float = -6.59  # band centre shift per metre of size above size[0]
    range_half_frac: float = 0.0294  # band half-width (+-12.5 mm)

    #: Rectangular-prism targets: near-square and small. The distal loop is round (its joints
    #: sit at their 25 deg stops), so round a box it touches the corners and stands off the
    #: faces' middles by about R (1 - sin(atan(aspect))) (R = circumradius): 0.38 R at aspect
    #: 0.8, 0.33 R at 0.9. Beyond ~6 mm that gap breaks the 8 mm hug band of the grasp check and
    #: the wrap is measured short of 290 deg. Measured (expert, 60 rollouts, first train boxes):
    #: aspect 0.8 wrapped 0/2 (15 and 18 mm), aspect 0.9 wrapped 15 and 18 mm but not 24 mm;
    #: a 19 mm box at aspect 0.93 stalls at 283-286 deg (face gap 6.2 mm), so boxes stop at 18 mm.
    rect_aspect: tuple[float, float] = (0.85, 0.95)
    rect_size: tuple[float, float] = (0.015, 0.018)
    #: Pentagrams: the star's points hold the loop off its valleys and the thin tip catches on
    #: them; 22-23 mm stars wrapped 2 of 3 at the band's near edge, 24 mm ones 2 of 4 grid cells.
    star_size: tuple[float, float] = (0.015, 0.022)
    #: Large cylinders: the far half of the band fails. Measured (expert, generator seeds): train
    #: cylinders of 21-23 mm failed 5 of 6 at band fraction 0.87-0.98 (best wraps stop short or
    #: < 3 links touch); the same 5 moved to fraction 0.5 planned 5/5, at 0.75 4/5 (the 21 mm one
    #: failed), while 20.2-20.6 mm cylinders passed at 0.63-0.89. Above this size a cylinder's
    #: band therefore ends at its centre. (Hexagons of 21-24 mm passed at 0.82: not trimmed.)
    cyl_far_trim_size: float = 0.0205

    def size_bounds(self, shape: Shape) -> tuple[float, float]:
        """Circumradius band (m) sampled for a target of ``shape``."""
        if shape is Shape.RECTANGULAR_PRISM:
            return self.rect_size
        return self.star_size if shape is Shape.PENTAGRAM else self.size

    def range_bounds(self, size: float, shape: Shape | None = None) -> tuple[float, float]:
        """Range band (fractions of L) sampled for a target of circumradius ``size`` (and
        ``shape``: cylinders above ``cyl_far_trim_size`` keep only the near half)."""
        c = self.range_centre_frac + self.range_slope_frac * (size - self.size[0])
        hi = c if shape is Shape.CYLINDER and size > self.cyl_far_trim_size else c + self.range_half_frac
        return max(self.range_frac[0], c - self.range_half_frac), min(self.range_frac[1], hi)


@dataclass(frozen=True)
class ReachRegion:
    """Reach targets farther out: polar about the base (range as a fraction of L, bearing).

    Held one-tendon curls at 1..100 % torque on the default model bring the distal quarter to
    within the reaching threshold of targets at range 0.15..0.34 m whose bearing off the rest
    line is at most ~65 deg near the base and ~40 deg far out (the tip's curl path runs from
    (0.30 m, 32 deg) at 10 % torque to (0.13 m, 57 deg) at 50 %). The allowed bearing therefore
    shrinks linearly from ``bearing_deg[1]`` at the near range to ``bearing_far_deg`` at the far
    range. Targets closer than 25 deg to the rest line are excluded (the straight body would
    almost touch them); the sampler also rejects any target the straight body already reaches.
    """

    range_frac: tuple[float, float] = (0.36, 0.80)
    bearing_deg: tuple[float, float] = (25.0, 65.0)
    bearing_far_deg: float = 40.0
    size: tuple[float, float] = (0.018, 0.034)

    def max_bearing(self, range_frac: float) -> float:
        """Largest bearing (deg) sampled at a range (fraction of L)."""
        lo, hi = self.range_frac
        t = min(max((range_frac - lo) / (hi - lo), 0.0), 1.0)
        return self.bearing_deg[1] + t * (self.bearing_far_deg - self.bearing_deg[1])


PACKING_REGION = PackingRegion()
GRASP_REGION = GraspRegion()
REACH_REGION = ReachRegion()

#: Number of distractors per reaching/grasping scene (inclusive range).
DISTRACTOR_COUNT = (2, 3)
#: Distractor circumradius range, m.
DISTRACTOR_SIZE = (0.015, 0.032)
#: Minimum clearance between any two objects' circumcircles, m (no two objects overlap; the gap
#: also keeps distractors out of the body's wrapping path around the target).
OBJECT_GAP = 0.02
#: Distractors stay this far (circumcircle gap) from the grasp/reach target, m.
DISTRACTOR_TARGET_GAP = 0.04
#: Every object's outline stays at least this far from the straight body's surface at reset, m
#: (checked on the model's real, tapered straight body, not only on the nominal rest line).
RESET_CLEARANCE = 0.010
#: Reach targets must start at least this far from the straight body's distal quarter, m
#: (twice the reaching threshold: the reset pose must never already count as reached).
REACH_START_GAP = 0.03
#: Cell size of the target-position key that assigns conditions to splits, m.
POSITION_CELL = 0.015
OBJECT_HEIGHT = (0.025, 0.04)
RECT_ASPECT = (0.45, 0.8)
#: Fraction of key cells assigned to the test split.
TEST_FRACTION = 0.5
MAX_TRIES = 200
#: Extra entry of a condition's seed key for its *confuser* coin (see ``get_condition``): a stream
#: of its own, so a condition whose coin says no is drawn exactly as with ``confusers=0``.
CONFUSER_STREAM = 7919


def split_of_cell(task: Task, cell: tuple) -> str:
    """Fixed (seed-independent) train/test assignment of a quantised condition key."""
    digest = hashlib.blake2b(repr((task.value, cell)).encode(), digest_size=8).digest()
    u = int.from_bytes(digest, "little") / 2**64
    return "test" if u < TEST_FRACTION else "train"


def condition_key(spec: SceneSpec) -> tuple:
    """The quantised key whose cell decides a condition's split (see module docstring)."""
    if spec.task is Task.PACKING:
        params = packing_params(spec.robot.reset_joints)
        cell = tuple(int(math.floor(v / c)) for v, c in zip(params, PACKING_REGION.cell))
        return (spec.direction.value if spec.direction else None,) + cell
    tgt = spec.target
    if tgt is None:
        raise ValueError(f"{spec.condition_id or 'spec'}: a {spec.task.value} condition has no target")
    return (
        tgt.shape.value,
        tgt.colour.value,
        int(math.floor(tgt.x / POSITION_CELL)),
        int(math.floor(tgt.y / POSITION_CELL)),
    )


# ----- packing ------------------------------------------------------------------------------
def packing_joints(bend_deg: float, skew: float, s_shape_deg: float, n: int = N_JOINTS) -> np.ndarray:
    """Smooth reset curve from the three packing parameters (see ``PackingRegion``)."""
    u = np.linspace(0.0, 1.0, n)
    w = np.exp(skew * (u - 0.5))
    w /= w.sum()
    s = np.sin(2 * math.pi * u)
    s /= np.abs(s).sum()
    return np.radians(bend_deg * w + s_shape_deg * s * 2.0)


def packing_params(joints: tuple[float, ...]) -> tuple[float, float]:
    """Two linear shape descriptors of a reset curve, in degrees: total bend and its first moment.

    ``bend = sum(q_i)``; ``moment = sum(q_i * (u_i - 0.5))`` with u_i = i/(J-1) (> 0 when the bend
    sits towards the tip, and the S-shaped component shows up here too). Both are linear in q, so
    a spec round-tripped through YAML (rounded angles) lands in the same cell.
    """
    q = np.degrees(np.asarray(joints, float))
    if q.size == 0:
        return (0.0, 0.0)
    u = np.linspace(0.0, 1.0, q.size)
    return float(q.sum()), float(np.dot(q, u - 0.5))


def _sample_packing(rng: np.random.Generator, split: str, index: int, phrasing: Phrasing) -> SceneSpec:
    reg = PACKING_REGION
    direction = (Direction.LEFT, Direction.RIGHT)[index % 2]  # balanced directions
    for _ in range(MAX_TRIES):
        bend = rng.uniform(*reg.bend_deg)
        skew = rng.uniform(*reg.skew)
        s_amp = rng.uniform(*reg.s_shape_deg)
        q = packing_joints(bend, skew, s_amp)
        if np.max(np.abs(np.degrees(q))) > reg.max_joint_deg:
            continue
        q = tuple(round(float(v), 5) for v in q)
        spec = SceneSpec(
            task=Task.PACKING,
            instruction=make_instruction(Task.PACKING, direction=direction, rng=rng, phrasing=phrasing),
            robot=RobotSpec(reset_joints=q),
            direction=direction,
        )
        body = body_from_joints(q)
        if not all(DEFAULT_WORKSPACE.contains(x, y, margin=0.02) for x, y in body.backbone):
            continue
        if split_of_cell(Task.PACKING, condition_key(spec)) == split:
            return spec
    raise RuntimeError(f"packing sampler: no {split} condition found in {MAX_TRIES} tries")


# ----- reaching / grasping ------------------------------------------------------------------
def _random_object(
    rng: np.random.Generator, shape: Shape, colour: Colour, x: float, y: float, size: float, role: Role,
    aspect_range: tuple[float, float] = RECT_ASPECT,
) -> ObjectSpec:
    aspect = round(float(rng.uniform(*aspect_range)), 3) if shape is Shape.RECTANGULAR_PRISM else 0.6
    return ObjectSpec(
        shape=shape,
        colour=colour,
        x=round(float(x), 4),
        y=round(float(y), 4),
        yaw=round(float(rng.uniform(-math.pi, math.pi)), 4),
        size=round(float(size), 4),
        height=round(float(rng.uniform(*OBJECT_HEIGHT)), 4),
        aspect=aspect,
        role=role,
        anchored=True,
    )


def _target_xy(task: Task, rng: np.random.Generator, shape: Shape) -> tuple[float, float, float]:
    side = 1.0 if rng.random() < 0.5 else -1.0
    length = body_length()
    reg = GRASP_REGION if task is Task.GRASPING else REACH_REGION
    size = rng.uniform(*(reg.size_bounds(shape) if isinstance(reg, GraspRegion) else reg.size))
    rho_frac = rng.uniform(*(reg.range_bounds(size, shape) if isinstance(reg, GraspRegion) else reg.range_frac))
    rho = length * rho_frac
    top = reg.max_bearing(rho_frac) if isinstance(reg, ReachRegion) else reg.bearing_deg[1]
    bearing = math.radians(rng.uniform(reg.bearing_deg[0], top))
    return rho * math.cos(bearing), side * rho * math.sin(bearing), size


def _clear(obj: ObjectSpec, others: list[ObjectSpec], gap: float) -> bool:
    return all(math.hypot(obj.x - o.x, obj.y - o.y) >= obj.size + o.size + gap for o in others)


def _straight_body() -> BodyState:
    return body_from_joints(np.zeros(N_JOINTS))


def _reset_gap(obj: ObjectSpec) -> float:
    """Gap between the object's outline and the straight body's surface, m."""
    from spirob.success import surface_gaps

    return float(surface_gaps(_straight_body(), obj)[2].min())


def _distal_gap(obj: ObjectSpec) -> float:
    from spirob.success import reaching_success

    return reaching_success(_straight_body(), obj).metrics["distal_gap_m"]


def _valid(spec: SceneSpec) -> bool:
    try:
        spec.validate()
    except SceneSpecError:
        return False
    return True


def _sample_object_scene(
    task: Task, rng: np.random.Generator, split: str, phrasing: Phrasing, keep_shape: Shape | None = None,
    confuser: bool = False,
) -> SceneSpec:
    """One reaching/grasping scene; ``confuser``: the first distractor takes the target's colour
    and another shape, so only the shape tells the two apart."""
    shapes, colours = list(Shape), list(Colour)
    for _ in range(MAX_TRIES):
        drawn, colour = shapes[rng.integers(len(shapes))], colours[rng.integers(len(colours))]
        shape = drawn if keep_shape is None else keep_shape  # a redraw keeps the slot's shape
        x, y, size = _target_xy(task, rng, shape)
        aspects = GRASP_REGION.rect_aspect if task is Task.GRASPING else RECT_ASPECT
        target = _random_object(rng, shape, colour, x, y, size, Role.TARGET, aspects)
        probe = SceneSpec(task=task, instruction="probe", objects=(target,))
        if not _valid(probe) or split_of_cell(task, condition_key(probe)) != split:
            continue
        if _reset_gap(target) < RESET_CLEARANCE:
            continue
        if task is Task.REACHING and _distal_gap(target) < REACH_START_GAP:
            continue
        objects = [target]
        n_distractors = int(rng.integers(DISTRACTOR_COUNT[0], DISTRACTOR_COUNT[1] + 1))
        for _ in range(MAX_TRIES):
            if len(objects) == 1 + n_distractors:
                break
            # The instruction must stay unambiguous: no distractor repeats the target's name.
            d_shape, d_colour = shapes[rng.integers(len(shapes))], colours[rng.integers(len(colours))]
            if confuser and len(objects) == 1:
                d_colour = colour
                if d_shape is shape:
                    d_shape = shapes[(shapes.index(shape) + 1 + int(rng.integers(len(shapes) - 1))) % len(shapes)]
            if (d_shape, d_colour) == (shape, colour):
                continue
            ws = DEFAULT_WORKSPACE
            d_size = rng.uniform(*DISTRACTOR_SIZE)
            dx = rng.uniform(ws.x_min + d_size, ws.x_max - d_size)
            dy = rng.uniform(ws.y_min + d_size, ws.y_max - d_size)
            cand = _random_object(rng, d_shape, d_colour, dx, dy, d_size, Role.DISTRACTOR)
            if not _clear(cand, objects[1:], OBJECT_GAP) or not _clear(cand, [target], DISTRACTOR_TARGET_GAP):
                continue
            if not _valid(SceneSpec(task=task, instruction="probe", objects=(target, cand))):
                continue
            if _reset_gap(cand) < RESET_CLEARANCE:
                continue
            objects.append(cand)
        if len(objects) != 1 + n_distractors:
            continue
        return SceneSpec(
            task=task,
            instruction=make_instruction(task, target=target, rng=rng, phrasing=phrasing),
            objects=tuple(objects),
        )
    raise RuntimeError(f"{task.value} sampler: no {split} condition found in {MAX_TRIES} tries")


# ----- public API ---------------------------------------------------------------------------
def default_count(task: Task | str, split: str) -> int:
    return DEFAULT_COUNTS[(Task(task), _check_split(split))]


def _check_split(split: str) -> str:
    if split not in SPLITS:
        raise ValueError(f"split: unknown value {split!r} (expected one of: {', '.join(SPLITS)})")
    return split


def sample_conditions(
    task: Task | str,
    split: str,
    n: int | None = None,
    seed: int = 0,
    phrasing: Phrasing | str = Phrasing.TRAIN,
    confusers: float = 0.0,
) -> list[SceneSpec]:
    """The ``split`` conditions of ``task``: ``n`` of them (default: the paper's count).

    Reproducible: the same (task, split, seed) gives the same list, and a longer list extends a
    shorter one (condition i depends only on (task, split, seed, i)). ``phrasing="heldout"``
    words the instructions with templates never used in training. ``confusers``: see
    ``get_condition``.
    """
    try:
        task = Task(task)
    except ValueError:
        raise ValueError(f"task: unknown value {task!r} (expected one of: {', '.join(t.value for t in Task)})") from None
    _check_split(split)
    try:
        phrasing = Phrasing(phrasing)
    except ValueError:
        raise ValueError(f"phrasing: unknown value {phrasing!r} (expected 'train' or 'heldout')") from None
    if n is None:
        n = default_count(task, split)
    if not isinstance(n, int) or n < 0:
        raise ValueError(f"n: must be a non-negative integer, got {n!r}")
    return [get_condition(task, split, i, seed, phrasing, confusers=confusers) for i in range(n)]


def get_condition(
    task: Task | str, split: str, index: int, seed: int = 0, phrasing: Phrasing | str = Phrasing.TRAIN,
    draw: int = 0, confusers: float = 0.0,
) -> SceneSpec:
    """Condition ``index`` of a split (only that condition's stream is drawn).

    ``draw`` > 0 is a *redraw* of that slot: an independent condition from the same split with
    the same task variables kept fixed (packing: the direction; reaching/grasping: the target
    shape), id ``<task>-<split>-<index>.d<draw>``. The demonstration generator fills a training
    slot whose condition the expert cannot solve with the next redraw, so the per-shape
    balance of the dataset survives conditions the expert fails on (``swim_demos.generate``).

    ``confusers`` (training layouts only, reaching/grasping): the probability that the scene's
    first distractor has the target's colour and another shape, so that only the shape tells
    them apart (a lever for a policy that finds targets by colour). The coin has its own stream:
    a condition it spares is the very condition drawn with ``confusers=0``, and the test split,
    which is never given the option, stays the paper's.
    """
    task = Task(task)
    _check_split(split)
    if not isinstance(index, int) or index < 0:
        raise ValueError(f"index: must be a non-negative integer, got {index!r}")
    if not isinstance(draw, int) or draw < 0:
        raise ValueError(f"draw: must be a non-negative integer, got {draw!r}")
    confuser = _confuser_coin(task, split, confusers, seed, index, draw)
    key = [int(seed), list(Task).index(task), SPLITS.index(split), index] + ([draw] if draw else [])
    rng = np.random.default_rng(key)
    if task is Task.PACKING:
        spec = _sample_packing(rng, split, index, Phrasing(phrasing))
    else:
        # the slot's own condition is the one with the same confusers: its target shape is kept
        shape = get_condition(task, split, index, seed, phrasing, confusers=confusers).target.shape if draw else None
        spec = _sample_object_scene(task, rng, split, Phrasing(phrasing), shape, confuser)
    cid = f"{task.value}-{split}-{index:04d}" + (f".d{draw}" if draw else "")
    return replace(spec, condition_id=cid).validate()


def check_confusers(confusers: float, split: str) -> None:
    """The one check of a ``confusers`` share, for the sampler and for whatever configures it
    (the demo generator checks before it writes a manifest): a number in [0, 1], and non-zero
    only for training layouts, so the held-out claim keeps the paper's test split."""
    if isinstance(confusers, bool) or not isinstance(confusers, (int, float)) or not 0.0 <= confusers <= 1.0:
        raise ValueError(f"confusers: must be a number in [0, 1], got {confusers!r}")
    if confusers and split != "train":
        raise ValueError(f"confusers: only training layouts may be changed (split {split!r}); "
                         "the test split stays the paper's")


def _confuser_coin(task: Task, split: str, confusers: float, seed: int, index: int, draw: int) -> bool:
    """Whether condition (index, draw) gets a same-colour distractor (``get_condition``)."""
    check_confusers(confusers, split)
    if confusers == 0.0 or task is Task.PACKING:
        return False
    key = [int(seed), list(Task).index(task), SPLITS.index(split), index, draw, CONFUSER_STREAM]
    return bool(np.random.default_rng(key).random() < confusers)
