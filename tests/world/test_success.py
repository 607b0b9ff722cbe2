"""Success checks on hand-constructed body states: a success and a near miss for each task."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spirob.sampling import body_from_joints, nominal_links
from spirob.scene import Colour, Direction, ObjectSpec, Role, SceneSpec, Shape, Task
from spirob.state import BodyState
from spirob.success import (
    GRASP_MIN_CONTACT_LINKS,
    GRASP_MIN_WRAP_DEG,
    PACKING_MAX_RADIUS_FRAC,
    PACKING_MIN_BEND_DEG,
    REACH_MAX_GAP,
    enclosing_radius,
    evaluate,
    grasping_success,
    packing_success,
    polygon_signed_distance,
    reaching_success,
    signed_bend,
)

LENGTHS, HALF_WIDTHS = nominal_links()


def curl(deg_per_joint: float, straight: int = 0, sign: float = 1.0) -> BodyState:
    """Model-geometry body: ``straight`` proximal joints at 0, the rest bent by deg_per_joint."""
    q = np.r_[np.zeros(straight), np.full(24 - straight, sign * math.radians(deg_per_joint))]
    return body_from_joints(q, LENGTHS, HALF_WIDTHS)


# ----- geometry helpers -------------------------------------------------------------------------
def test_enclosing_radius_of_known_sets():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], float)
    assert enclosing_radius(square) == pytest.approx(math.sqrt(2) / 2)
    tri = np.array([[0, 0], [2, 0], [1, 0.1]])  # obtuse: the diameter circle is the answer
    assert enclosing_radius(tri) == pytest.approx(1.0)


def test_polygon_signed_distance_inside_negative():
    sq = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
    d = polygon_signed_distance(np.array([[0, 0], [3, 0], [0.5, 0]]), sq)
    assert d == pytest.approx([-1.0, 2.0, -0.5])


def test_signed_bend_sums_joint_angles_and_respects_base_yaw():
    q = np.radians(np.linspace(-5, 20, 24))
    body = body_from_joints(q, LENGTHS, HALF_WIDTHS, base=(0.1, 0.2, 0.7))
    assert signed_bend(body, base_yaw=0.7) == pytest.approx(q.sum())


# ----- packing ------------------------------------------------------------------------------------
def test_packing_full_curl_succeeds_in_its_direction_only():
    left = curl(25.0)  # every joint at the 25 deg limit: the model's fully rolled spiral
    res = packing_success(left, Direction.LEFT)
    assert res.success, res.reason
    assert res.metrics["bend_deg"] == pytest.approx(600.0)
    assert res.metrics["radius_frac"] < PACKING_MAX_RADIUS_FRAC
    assert not packing_success(left, Direction.RIGHT).success
    right = curl(25.0, sign=-1.0)
    assert packing_success(right, "right").success


def test_packing_near_miss_on_bend():
    # 350 deg: compact enough, but not beyond one full turn.
    body = curl(350.0 / 24)
    res = packing_success(body, Direction.LEFT)
    assert res.metrics["bend_deg"] == pytest.approx(350.0)
    assert res.metrics["bend_deg"] < PACKING_MIN_BEND_DEG
    assert not res.success and "not beyond" in res.reason
    assert packing_success(curl(375.0 / 24 * 1.2), Direction.LEFT).success  # 450 deg, compact


def test_packing_near_miss_on_compactness():
    # Base quarter straight, the rest rolled tight: 450 deg of bend but sticking out.
    body = curl(25.0, straight=6)
    res = packing_success(body, Direction.LEFT)
    assert res.metrics["bend_deg"] > PACKING_MIN_BEND_DEG
    assert res.metrics["radius_frac"] > PACKING_MAX_RADIUS_FRAC
    assert not res.success and "not compact" in res.reason


def test_packing_straight_body_fails():
    res = packing_success(curl(0.0), Direction.LEFT)
    assert not res.success
    assert res.metrics["radius_frac"] == pytest.approx(0.5)


# ----- reaching -----------------------------------------------------------------------------------
def _cylinder_beyond_tip(body: BodyState, gap: float, size: float = 0.025) -> ObjectSpec:
    """A cylinder straight ahead of the tip whose outline is ``gap`` from the tip's surface."""
    tip = body.tip
    x = tip[0] + HALF_WIDTHS[-1] + gap + size
    return ObjectSpec(Shape.CYLINDER, Colour.RED, x, tip[1], size=size, role=Role.TARGET)


def test_reaching_success_and_near_miss():
    body = curl(0.0)
    hit = reaching_success(body, _cylinder_beyond_tip(body, 0.010))
    assert hit.success, hit.reason
    assert hit.metrics["distal_gap_m"] == pytest.approx(0.010, abs=1e-6)
    miss = reaching_success(body, _cylinder_beyond_tip(body, REACH_MAX_GAP + 0.005))
    assert not miss.success
    assert miss.metrics["distal_gap_m"] == pytest.approx(REACH_MAX_GAP + 0.005, abs=1e-6)


def test_reaching_counts_only_the_distal_portion():
    body = curl(0.0)
    # A hexagon 5 mm beside the body's proximal third: close to the body, not to its distal part.
    hw = HALF_WIDTHS[3]
    x = float(body.backbone[3, 0] + body.backbone[4, 0]) / 2
    obj = ObjectSpec(Shape.HEXAGONAL_PRISM, Colour.BLUE, x, hw + 0.005 + 0.03 * math.sqrt(3) / 2,
                     yaw=math.pi / 6 * 0, size=0.03, role=Role.TARGET)
    res = reaching_success(body, obj)
    assert res.metrics["body_gap_m"] < REACH_MAX_GAP
    assert not res.success


# ----- grasping -----------------------------------------------------------------------------------
def wrap_body(target: ObjectSpec, wrap_deg: float, clearance: float = 0.001, n_arc: int = 20) -> BodyState:
    """Straight approach along y = target.y - rho, then an arc of ``wrap_deg`` around the centre."""
    hw_arc = 0.004
    rho = target.size + hw_arc + clearance
    n_straight = 25 - n_arc  # links
    start = np.array([0.0, target.y - rho])
    tangent = np.array([target.x, target.y - rho])
    straight = start + np.linspace(0, 1, n_straight + 1)[:, None] * (tangent - start)
    ang = -math.pi / 2 + np.radians(np.linspace(0, wrap_deg, n_arc + 1))[1:]
    arc = np.stack([target.x + rho * np.cos(ang), target.y + rho * np.sin(ang)], axis=1)
    backbone = np.vstack([straight, arc])
    hw = np.full(25, hw_arc)
    return BodyState(backbone=backbone, link_half_widths=hw)


TARGET = ObjectSpec(Shape.CYLINDER, Colour.GREEN, 0.25, 0.06, size=0.025, role=Role.TARGET)


def test_grasping_wrap_succeeds_with_geometric_contacts():
    res = grasping_success(wrap_body(TARGET, 330.0), TARGET)
    assert res.success, res.reason
    # the arc plus the tangent approach's short hugging stretch
    assert 330.0 - 2.0 <= res.metrics["wrap_deg"] <= 330.0 + 45.0
    assert res.metrics["contacts_from_simulator"] == 0.0
    assert res.metrics["contact_links"] >= GRASP_MIN_CONTACT_LINKS


def test_grasping_near_miss_on_wrap_angle():
    res = grasping_success(wrap_body(TARGET, 240.0), TARGET)
    assert res.metrics["wrap_deg"] < GRASP_MIN_WRAP_DEG
    assert not res.success and "not beyond" in res.reason


def test_grasping_near_miss_loose_wrap():
    # Full angle, but 2 cm off the surface: circling the target is not hugging it.
    res = grasping_success(wrap_body(TARGET, 340.0, clearance=0.02), TARGET)
    assert not res.success


def test_grasping_uses_simulator_contact_flags():
    body = wrap_body(TARGET, 330.0)
    few = np.zeros(25, bool)
    few[[20, 22]] = True
    res = grasping_success(BodyState(body.backbone, body.link_half_widths, target_contacts=few), TARGET)
    assert res.metrics["contacts_from_simulator"] == 1.0
    assert not res.success and "links touch" in res.reason
    many = np.zeros(25, bool)
    many[[10, 14, 18, 22]] = True
    assert grasping_success(BodyState(body.backbone, body.link_half_widths, target_contacts=many), TARGET).success
    with pytest.raises(ValueError, match="target_contacts"):
        grasping_success(BodyState(body.backbone, body.link_half_widths, target_contacts=few[:5]), TARGET)


def test_grasping_wraps_a_pentagram_across_its_valleys():
    star = ObjectSpec(Shape.PENTAGRAM, Colour.RED, 0.25, 0.06, yaw=0.3, size=0.025, role=Role.TARGET)
    res = grasping_success(wrap_body(star, 330.0), star)
    assert res.success, res.reason


def test_straight_body_beside_target_is_no_grasp():
    body = curl(0.0)
    obj = ObjectSpec(Shape.CYLINDER, Colour.RED, 0.3, 0.025 + 0.01 + 0.003, size=0.025, role=Role.TARGET)
    res = grasping_success(body, obj)
    assert res.metrics["wrap_deg"] < 150.0
    assert not res.success


# ----- dispatch and bad input -------------------------------------------------------------------
def test_evaluate_dispatches_on_the_spec_task():
    pack = SceneSpec(Task.PACKING, "curl to the right", direction=Direction.RIGHT)
    assert evaluate(pack, curl(25.0, sign=-1.0)).success
    assert evaluate(pack, curl(25.0)).task is Task.PACKING
    grasp = SceneSpec(Task.GRASPING, "grasp the green cylinder", objects=(TARGET,))
    r = evaluate(grasp, wrap_body(TARGET, 330.0))
    assert r.success and r.task is Task.GRASPING
    reach = SceneSpec(Task.REACHING, "reach the green cylinder", objects=(TARGET,))
    assert evaluate(reach, wrap_body(TARGET, 330.0)).task is Task.REACHING


def test_bad_state_is_rejected_naming_the_field():
    body = curl(10.0)
    bad = body.backbone.copy()
    bad[4, 1] = np.nan
    with pytest.raises(ValueError, match="state.backbone"):
        packing_success(BodyState(bad, body.link_half_widths), "left")
    with pytest.raises(ValueError, match="state.link_half_widths"):
        reaching_success(BodyState(body.backbone, body.link_half_widths[:-1]), TARGET)
    with pytest.raises(ValueError, match="direction"):
        packing_success(body, "up")


# ----- on the real simulator ----------------------------------------------------------------------
def test_checks_on_simulated_curls_and_wraps():
    """Held torques on the MuJoCo model: full curl packs, a ramped curl wraps, straight does not."""
    from spirob.env import SpiRobEnv
    from spirob.sampling import sample_conditions

    env = SpiRobEnv(render=False)
    hi = float(env.command_high[0])
    pack = sample_conditions("packing", "train", n=2)[1]  # a "right" condition
    env.reset(pack)
    assert not evaluate(pack, env.body_state()).success
    for _ in range(25):
        env.step(np.array([0.0, hi]))
    assert evaluate(pack, env.body_state()).success
    assert not packing_success(env.body_state(), Direction.LEFT).success

    target = ObjectSpec(Shape.CYLINDER, Colour.BLUE, 0.276, 0.071, size=0.021, role=Role.TARGET)
    grasp = SceneSpec(Task.GRASPING, "grasp the blue cylinder", objects=(target,))
    env.reset(grasp)
    straight = env.body_state()
    assert not evaluate(grasp, straight).success
    for k in range(40):
        env.step(np.array([hi * min(1.0, (k + 1) / 25), 0.0]))
    res = evaluate(grasp, env.body_state())
    assert res.success, res.reason
    assert res.metrics["contacts_from_simulator"] == 1.0

    reach_target = ObjectSpec(Shape.HEXAGONAL_PRISM, Colour.RED, 0.16, 0.16, size=0.025, role=Role.TARGET)
    reach = SceneSpec(Task.REACHING, "reach the red hexagonal prism", objects=(reach_target,))
    env.reset(reach)
    assert not evaluate(reach, env.body_state()).success
    gaps = []
    for f in (0.2, 0.25, 0.3, 0.35):
        env.reset(reach)
        for _ in range(25):
            env.step(np.array([hi * f, 0.0]))
        gaps.append(evaluate(reach, env.body_state()).metrics["distal_gap_m"])
    assert min(gaps) <= REACH_MAX_GAP
