"""Task success from the final body configuration (the paper judges the final state only).

All checks read a ``BodyState`` (backbone polyline, link half-widths, optional target contacts)
and the ``SceneSpec``, never simulator handles, so they work on simulated, hand-made and
camera-estimated states alike. Lengths are metres; thresholds are module constants, justified
where they are defined and summarised in docs/tasks.md.

* packing  — the body is curled beyond one full turn in the instructed direction *and* is
  compact (small enclosing circle).
* reaching — some point of the distal quarter of the body is within a few body widths' worth of
  millimetres of the instructed object's outline.
* grasping — a contiguous stretch of body hugging the target winds well past 270 degrees around
  its centre, with several links touching it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from spirob.scene import Direction, ObjectSpec, SceneSpec, Task
from spirob.state import BodyState

# ----- thresholds -----------------------------------------------------------------------------
#: Packing: minimum cumulative signed bend (tip heading minus base heading) in the instructed
#: direction. "Fully curled" in SpiRob means the body has rolled into a spiral; one full turn is
#: the least for which the tip has come back round past the base direction. Reset poses bend at
#: most 90 degrees (sampling.PackingRegion), so a start can never pass by itself.
PACKING_MIN_BEND_DEG = 360.0
#: Packing: maximum radius of the smallest circle enclosing the backbone, as a fraction of the
#: body's arc length L. Straight = 0.5 L; a uniform one-turn circle = 1/(2 pi) = 0.16 L; a log
#: spiral rolled to the base ~0.15-0.2 L. A body whose base half stays straight while the tip rolls
#: up has >= ~0.3 L, so 0.25 L separates "packed" from "tip curled only".
PACKING_MAX_RADIUS_FRAC = 0.25
#: Reaching: the distal portion is the last quarter of the arc length (from the 3/4 VSP anchor to
#: the tip), the part the paper calls "distal".
REACH_DISTAL_FRACTION = 0.25
#: Reaching: largest allowed gap between the body's surface (centre line minus half-width) in
#: the distal portion and the target outline. 15 mm is below the smallest target circumradius
#: (18 mm) and well below the 40 mm distractor clearance around targets, so "close to the target"
#: cannot be confused with "close to a neighbour", and it is ~6 px in the 256 px top view (a
#: clearly visible approach) while tolerating open-loop playback error.
REACH_MAX_GAP = 0.015
#: Grasping: a body point "hugs" the target when its surface gap to the outline is at most this.
#: Measured to the outline's convex hull (a wrapped body bridges a star's valleys and a prism's
#: faces); 8 mm tolerates the links' polygonal chords and soft-contact slack while keeping the
#: stretch of a merely tangent approach short: a straight link tangent to a 25 mm cylinder
#: already hugs it over ~30-40 deg, which the wrap angle below includes.
GRASP_HUG_GAP = 0.008
#: Grasping: minimum winding angle of the longest contiguous hugging stretch about the target
#: centre. Caging argument: a wrap of radius r = R + w (R target radius, w body half-width,
#: w/R ~ 0.2..0.3 here) with opening angle a has an opening chord 2 r sin(a/2) narrower than the
#: target's diameter 2R when a < ~105 deg, i.e. a true wrap past ~255 deg holds a round target in
#: the plane. The measured angle also counts the tangent approach that hugs the target for
#: ~30-35 deg, so 290 deg measured = a true wrap of ~255-260 deg: well past 270 as measured, and at
#: the caging limit in fact. (The model's 25 deg joint limit caps wraps of 16..24 mm targets at
#: ~300-320 deg measured, so a stricter bar would reject most real wraps.)
GRASP_MIN_WRAP_DEG = 290.0
#: Grasping: minimum number of links touching the target ("several links in contact").
GRASP_MIN_CONTACT_LINKS = 3
#: Grasping: when the state carries no contact flags, a link counts as touching when its
#: geometric surface gap is at most this (contact margin plus polyline discretisation).
GEOMETRIC_CONTACT_TOL = 0.003
#: Backbone resampling step for distance and winding measures, m.
SAMPLE_STEP = 0.002


@dataclass(frozen=True)
class SuccessResult:
    success: bool
    task: Task
    metrics: dict[str, float] = field(default_factory=dict)
    reason: str = ""


# ----- geometry helpers -----------------------------------------------------------------------
def _check_state(state: BodyState) -> None:
    bb = np.asarray(state.backbone, float)
    if bb.ndim != 2 or bb.shape[1] != 2 or bb.shape[0] < 2:
        raise ValueError(f"state.backbone: expected shape (L+1, 2) with L >= 1, got {bb.shape}")
    if not np.all(np.isfinite(bb)):
        raise ValueError("state.backbone: contains NaN or infinite coordinates")
    hw = np.asarray(state.link_half_widths, float)
    if hw.shape != (bb.shape[0] - 1,):
        raise ValueError(f"state.link_half_widths: expected {bb.shape[0] - 1} values, got shape {hw.shape}")
    if not np.all(np.isfinite(hw)) or np.any(hw < 0):
        raise ValueError("state.link_half_widths: must be finite and non-negative")


def resample(state: BodyState, step: float = SAMPLE_STEP) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Dense points along the backbone: (points (M,2), arc length (M,), half-width (M,), link (M,))."""
    bb = np.asarray(state.backbone, float)
    pts, arc, hws, links = [], [], [], []
    s0 = 0.0
    for i in range(len(bb) - 1):
        a, b = bb[i], bb[i + 1]
        seg = float(np.linalg.norm(b - a))
        k = max(1, int(math.ceil(seg / step)))
        t = np.arange(k) / k
        pts.append(a + t[:, None] * (b - a))
        arc.append(s0 + t * seg)
        hws.append(np.full(k, state.link_half_widths[i]))
        links.append(np.full(k, i))
        s0 += seg
    pts.append(bb[-1:])
    arc.append([s0])
    hws.append([state.link_half_widths[-1]])
    links.append([len(bb) - 2])
    return np.vstack(pts), np.concatenate(arc), np.concatenate(hws), np.concatenate(links).astype(int)


def polygon_signed_distance(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Distance from each point to a closed polygon's outline; negative inside (even-odd rule)."""
    p = np.asarray(points, float)[:, None, :]
    a = polygon[None, :, :]
    b = np.roll(polygon, -1, axis=0)[None, :, :]
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, axis=2) / np.sum(ab * ab, axis=2), 0.0, 1.0)
    d = np.linalg.norm(p - (a + t[..., None] * ab), axis=2).min(axis=1)
    px, py = p[:, 0, 0][:, None], p[:, 0, 1][:, None]
    ax, ay, bx, by = a[..., 0], a[..., 1], b[..., 0], b[..., 1]
    crosses = ((ay > py) != (by > py)) & (px < (bx - ax) * (py - ay) / (by - ay + 1e-300) + ax)
    inside = np.sum(crosses, axis=1) % 2 == 1
    return np.where(inside, -d, d)


def enclosing_radius(points: np.ndarray) -> float:
    """Radius of the smallest circle enclosing the points (exact, brute force over pairs/triples)."""
    pts = np.unique(np.round(np.asarray(points, float), 9), axis=0)
    if len(pts) == 1:
        return 0.0
    best = math.inf
    tol = 1e-9
    n = len(pts)
    for i in range(n):
        for j in range(i + 1, n):
            c = (pts[i] + pts[j]) / 2
            r = np.linalg.norm(pts[i] - c)
            if r < best and np.all(np.linalg.norm(pts - c, axis=1) <= r + tol):
                best = r
    if n >= 3:
        for i in range(n):
            for j in range(i + 1, n):
                for k in range(j + 1, n):
                    c = _circumcentre(pts[i], pts[j], pts[k])
                    if c is None:
                        continue
                    r = float(np.linalg.norm(pts[i] - c))
                    if r < best and np.all(np.linalg.norm(pts - c, axis=1) <= r + tol):
                        best = r
    return float(best)


def _circumcentre(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray | None:
    d = 2 * (a[0] * (b[1] - c[1]) + b[0] * (c[1] - a[1]) + c[0] * (a[1] - b[1]))
    if abs(d) < 1e-14:
        return None
    sa, sb, sc = a @ a, b @ b, c @ c
    ux = (sa * (b[1] - c[1]) + sb * (c[1] - a[1]) + sc * (a[1] - b[1])) / d
    uy = (sa * (c[0] - b[0]) + sb * (a[0] - c[0]) + sc * (b[0] - a[0])) / d
    return np.array([ux, uy])


def signed_bend(state: BodyState, base_yaw: float = 0.0) -> float:
    """Cumulative signed bend from the base mount to the tip, rad (+ = counter-clockwise = left)."""
    d = np.diff(np.asarray(state.backbone, float), axis=0)
    keep = np.linalg.norm(d, axis=1) > 1e-12
    h = np.arctan2(d[keep, 1], d[keep, 0])
    first = (h[0] - base_yaw + math.pi) % (2 * math.pi) - math.pi
    turns = (np.diff(h) + math.pi) % (2 * math.pi) - math.pi
    return float(first + turns.sum())


# ----- the three checks -----------------------------------------------------------------------
def packing_success(state: BodyState, direction: Direction | str, base_yaw: float = 0.0) -> SuccessResult:
    """Curled beyond one full turn in ``direction`` and compact (see the PACKING_* constants)."""
    _check_state(state)
    try:
        direction = Direction(direction)
    except ValueError:
        raise ValueError(f"direction: unknown value {direction!r} (expected 'left' or 'right')") from None
    sign = 1.0 if direction is Direction.LEFT else -1.0
    bend = math.degrees(sign * signed_bend(state, base_yaw))
    length = float(state.arc_length()[-1])
    radius = enclosing_radius(state.backbone)
    frac = radius / length if length > 0 else math.inf
    metrics = {"bend_deg": bend, "enclosing_radius_m": radius, "radius_frac": frac, "body_length_m": length}
    ok_bend = bend > PACKING_MIN_BEND_DEG
    ok_compact = frac <= PACKING_MAX_RADIUS_FRAC
    if ok_bend and ok_compact:
        reason = f"curled {bend:.0f} deg to the {direction.value}, enclosing radius {frac:.2f} L"
    elif not ok_bend:
        reason = f"bend {bend:.0f} deg to the {direction.value} is not beyond {PACKING_MIN_BEND_DEG:.0f} deg"
    else:
        reason = f"enclosing radius {frac:.2f} L exceeds {PACKING_MAX_RADIUS_FRAC} L (not compact)"
    return SuccessResult(ok_bend and ok_compact, Task.PACKING, metrics, reason)


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (Andrew's monotone chain)."""
    pts = sorted(map(tuple, np.asarray(points, float)))

    def half(seq):
        out: list[tuple[float, float]] = []
        for p in seq:
            while len(out) >= 2 and (
                (out[-1][0] - out[-2][0]) * (p[1] - out[-2][1]) - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])
            ) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(reversed(pts))
    return np.array(lower[:-1] + upper[:-1])


def surface_gaps(
    state: BodyState, target: ObjectSpec, hull: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Resampled backbone and each sample's body-surface gap to the target outline, m.

    ``hull=True`` measures to the outline's convex hull: a body wrapping a star bridges from tip
    to tip and cannot follow its valleys, so "hugging" is judged against the hull.
    """
    pts, arc, hw, links = resample(state)
    outline = target.footprint()
    gap = polygon_signed_distance(pts, convex_hull(outline) if hull else outline) - hw
    return pts, arc, gap, links


def reaching_success(state: BodyState, target: ObjectSpec) -> SuccessResult:
    """The distal quarter of the body comes within REACH_MAX_GAP of the target outline."""
    _check_state(state)
    pts, arc, gap, _ = surface_gaps(state, target)
    distal = arc >= (1.0 - REACH_DISTAL_FRACTION) * arc[-1]
    distal_gap = float(gap[distal].min())
    tip_gap = float(gap[-1])
    metrics = {"distal_gap_m": distal_gap, "tip_gap_m": tip_gap, "body_gap_m": float(gap.min())}
    ok = distal_gap <= REACH_MAX_GAP
    verdict = "within" if ok else "not within"
    reason = f"distal gap {distal_gap * 1000:.1f} mm {verdict} {REACH_MAX_GAP * 1000:.0f} mm of the {target.name}"
    return SuccessResult(ok, Task.REACHING, metrics, reason)


def wrap_angle(state: BodyState, target: ObjectSpec, hug_gap: float = GRASP_HUG_GAP) -> float:
    """Largest |winding| about the target centre of a contiguous stretch hugging its hull, deg."""
    pts, _, gap, _ = surface_gaps(state, target, hull=True)
    ang = np.arctan2(pts[:, 1] - target.y, pts[:, 0] - target.x)
    dang = (np.diff(ang) + math.pi) % (2 * math.pi) - math.pi
    near = gap <= hug_gap
    best, i, n = 0.0, 0, len(pts)
    while i < n:
        if not near[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and near[j + 1]:
            j += 1
        best = max(best, abs(float(dang[i:j].sum())))
        i = j + 1
    return math.degrees(best)


def contact_links(state: BodyState, target: ObjectSpec) -> tuple[int, str]:
    """Links touching the target: the state's contact flags if present, else geometric."""
    if np.asarray(state.target_contacts).size == state.n_links:
        return int(np.count_nonzero(state.target_contacts)), "simulator"
    if np.asarray(state.target_contacts).size not in (0, state.n_links):
        raise ValueError(
            f"state.target_contacts: expected {state.n_links} flags (one per link) or none, "
            f"got {np.asarray(state.target_contacts).size}"
        )
    _, _, gap, links = surface_gaps(state, target)
    touching = np.unique(links[gap <= GEOMETRIC_CONTACT_TOL])
    return int(touching.size), "geometry"


def grasping_success(state: BodyState, target: ObjectSpec) -> SuccessResult:
    """The body winds past GRASP_MIN_WRAP_DEG around the target with enough links in contact."""
    _check_state(state)
    wrap = wrap_angle(state, target)
    n_contact, source = contact_links(state, target)
    _, _, gap, _ = surface_gaps(state, target)
    metrics = {
        "wrap_deg": wrap,
        "contact_links": float(n_contact),
        "contacts_from_simulator": 1.0 if source == "simulator" else 0.0,
        "min_gap_m": float(gap.min()),
    }
    ok_wrap = wrap > GRASP_MIN_WRAP_DEG
    ok_contact = n_contact >= GRASP_MIN_CONTACT_LINKS
    if ok_wrap and ok_contact:
        reason = f"wraps {wrap:.0f} deg round the {target.name} with {n_contact} links in contact ({source})"
    elif not ok_wrap:
        reason = f"wrap {wrap:.0f} deg round the {target.name} is not beyond {GRASP_MIN_WRAP_DEG:.0f} deg"
    else:
        reason = f"only {n_contact} links touch the {target.name} (need {GRASP_MIN_CONTACT_LINKS}, {source})"
    return SuccessResult(ok_wrap and ok_contact, Task.GRASPING, metrics, reason)


def evaluate(spec: SceneSpec, state: BodyState) -> SuccessResult:
    """Judge the final ``state`` against the task of ``spec``."""
    if spec.task is Task.PACKING:
        if spec.direction is None:
            raise ValueError(f"{spec.condition_id or 'spec'}.direction: a packing spec needs a direction")
        return packing_success(state, spec.direction, spec.robot.base_yaw)
    target = spec.target
    if target is None:
        raise ValueError(f"{spec.condition_id or 'spec'}.objects: a {spec.task.value} spec has no target")
    if spec.task is Task.REACHING:
        return reaching_success(state, target)
    return grasping_success(state, target)
