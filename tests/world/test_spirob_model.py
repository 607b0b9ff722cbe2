"""Model generation: spiral geometry, counts, determinism, object collision roles."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from spirob.builder import build, scene_xml
from spirob.model import ParamsError, SpiRobParams
from spirob.scene import Colour, ObjectSpec, Role, SceneSpec, Shape, Task


@pytest.mark.parametrize(
    "b, dtheta",
    [(0.08, 30.0), (0.20, 25.0), (0.30, 5.0), (0.15, 15.0)],
)
def test_model_builds_for_spiral_parameters(b: float, dtheta: float) -> None:
    p = SpiRobParams(spiral_b=b, dtheta_deg=dtheta)
    m = build(None, p).model
    hinges = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    assert len(hinges) == 24 and m.njnt == 24
    assert m.ntendon == 2 and m.nu == 2
    assert all(np.allclose(m.jnt_axis[j], [0, 0, 1]) for j in hinges)  # table-plane joints
    # each unit is the previous one scaled by e^{-b dtheta}
    q = math.exp(-b * math.radians(dtheta))
    L = p.link_lengths()
    assert np.allclose(L[1:] / L[:-1], q)
    # stiffness ~ q^2, damping ~ q per joint (the reference scaling)
    k = m.jnt_stiffness[hinges]
    c = m.dof_damping[m.jnt_dofadr[hinges]]
    assert np.allclose(k[1:] / k[:-1], q**2, rtol=1e-4)
    assert np.allclose(c[1:] / c[:-1], q, rtol=1e-4)
    # bodies really taper: mass shrinks at least like area (q^2 per unit; thickness has a floor)
    mass = m.body_mass[[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"unit{i}") for i in (0, 24)]]
    assert mass[1] / mass[0] <= q ** (2 * 24) * 1.05


def test_params_validation_names_the_field() -> None:
    with pytest.raises(ParamsError, match="spool_radius"):
        SpiRobParams(spool_radius=0.0).validate()
    with pytest.raises(ParamsError, match="timestep"):
        SpiRobParams(timestep=0.005).validate()
    with pytest.raises(ParamsError, match="base_stiffness"):
        SpiRobParams(base_stiffness=float("nan")).validate()
    with pytest.raises(ParamsError, match="nonsense"):
        SpiRobParams.from_dict({"nonsense": 1})


def test_actuators_are_pull_only_torque_motors_on_spools() -> None:
    p = SpiRobParams(spool_radius=0.01, torque_max=0.2)
    m = build(None, p).model
    assert np.allclose(m.actuator_ctrlrange, [[0.0, 0.2], [0.0, 0.2]])
    # gear -1/r: a torque tau pulls the tendon with tau / r newtons (shortening direction)
    assert np.allclose(m.actuator_gear[:, 0], -1.0 / 0.01)


def _spec(role: Role = Role.TARGET, shape: Shape = Shape.PENTAGRAM) -> SceneSpec:
    objs = (ObjectSpec(shape, Colour.RED, 0.25, 0.08, size=0.03, role=role),)
    if role is Role.DISTRACTOR:
        return SceneSpec(Task.PACKING, "curl left", objects=objs, direction="left")  # type: ignore[arg-type]
    return SceneSpec(Task.GRASPING, "grasp the red pentagram", objects=objs)


def test_build_is_deterministic_and_cached_per_geometry() -> None:
    a, b = _spec(), _spec()
    assert scene_xml(a) == scene_xml(b)
    m1, m2 = build(a).model, build(b).model
    assert m1 is m2  # cached compiled model
    # instruction does not change geometry; the object's pose does
    c = SceneSpec(Task.GRASPING, "wrap the red star", objects=a.objects)
    assert build(c).model is m1
    moved = SceneSpec(Task.GRASPING, "x", objects=(ObjectSpec(Shape.PENTAGRAM, Colour.RED, 0.26, 0.08, size=0.03, role=Role.TARGET),))
    assert build(moved).model is not m1


def test_pentagram_is_convex_pieces_and_roles_set_contacts() -> None:
    m = build(_spec()).model
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "obj0")
    geoms = np.nonzero(m.geom_bodyid == body)[0]
    assert len(geoms) == 6  # inner pentagon + 5 tip triangles
    assert all(m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH for g in geoms)
    assert all(m.geom_conaffinity[g] == 1 and m.geom_contype[g] == 0 for g in geoms)
    assert m.body_jntnum[body] == 0  # anchored: welded to the world
    d = build(_spec(Role.DISTRACTOR, Shape.CYLINDER)).model
    g = mujoco.mj_name2id(d, mujoco.mjtObj.mjOBJ_GEOM, "obj0")
    assert d.geom_contype[g] == 0 and d.geom_conaffinity[g] == 0


def test_unanchored_target_gets_planar_joints() -> None:
    objs = (ObjectSpec(Shape.CYLINDER, Colour.BLUE, 0.25, 0.08, size=0.03, role=Role.TARGET, anchored=False),)
    m = build(SceneSpec(Task.GRASPING, "grasp", objects=objs)).model
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "obj0")
    assert m.body_jntnum[body] == 3
