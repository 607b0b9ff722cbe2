"""The target's mark: its corner nearest the robot's base, the pose label ``grounding.mark_weight``
trains the locator on (``swim_demos.dataset.target_mark_xy``)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from spirob.sampling import get_condition
from spirob.scene import Shape, Task
from swim_demos.dataset import _target_points, target_mark_xy
from swim_demos.mirror import mirror_sample, mirror_spec


def _with_target(spec, **changes):
    objects = list(spec.objects)
    i = spec.target_index
    objects[i] = dataclasses.replace(objects[i], **changes)
    return dataclasses.replace(spec, objects=tuple(objects))


def _grasp_of(shape: Shape):
    for i in range(60):
        spec = get_condition(Task.GRASPING, "train", i)
        if Shape(spec.target.shape) is shape:
            return spec
    raise AssertionError(f"no {shape} target in the first 60 grasping conditions")


def test_a_box_mark_is_its_corner_nearest_the_base_and_follows_its_yaw_up_to_its_symmetry():
    spec = _with_target(_grasp_of(Shape.RECTANGULAR_PRISM), yaw=0.3, aspect=0.6)  # a near-square box turns into itself
    t = spec.target
    mark = target_mark_xy(spec)
    corners = t.footprint()
    base = np.array([spec.robot.base_x, spec.robot.base_y])
    dist = np.hypot(*(corners - base).T)
    np.testing.assert_allclose(mark, corners[np.argmin(dist)])
    assert np.hypot(*(mark - base)) == pytest.approx(dist.min())
    # a half turn is the same box, so the same mark; a quarter turn is another pose, another mark
    np.testing.assert_allclose(target_mark_xy(_with_target(spec, yaw=0.3 + math.pi)), mark, atol=1e-9)
    turned = target_mark_xy(_with_target(spec, yaw=0.3 + math.pi / 2))
    assert np.hypot(*(turned - mark)) > 0.3 * t.size
    # the centre does not move with the yaw; the mark does: the pose the centre label lacks
    assert np.hypot(mark[0] - t.x, mark[1] - t.y) == pytest.approx(t.size)


def test_a_star_mark_is_a_tip_and_a_cylinder_or_packing_has_none():
    star = _grasp_of(Shape.PENTAGRAM)
    for yaw in np.linspace(0.0, 2 * math.pi / 5, 12):  # whichever way it points: a tip, never a notch
        m = target_mark_xy(_with_target(star, yaw=float(yaw)))
        assert np.hypot(m[0] - star.target.x, m[1] - star.target.y) == pytest.approx(star.target.size), yaw
    mark = target_mark_xy(star)
    np.testing.assert_allclose(target_mark_xy(_with_target(star, yaw=star.target.yaw + 2 * math.pi / 5)), mark,
                               atol=1e-9)
    assert target_mark_xy(_grasp_of(Shape.CYLINDER)) is None
    assert target_mark_xy(get_condition(Task.PACKING, "train", 0)) is None


def test_dataset_marks_are_projected_like_the_centre_and_mirror_with_the_image():
    box = _grasp_of(Shape.RECTANGULAR_PRISM)
    episodes = [{"spec": box.to_dict()}, {"spec": _grasp_of(Shape.CYLINDER).to_dict()},
                {"spec": get_condition(Task.PACKING, "train", 0).to_dict()}, {}]
    uvs, marks = _target_points(episodes)
    assert np.isfinite(uvs[:2]).all() and np.isnan(uvs[2:]).all()
    assert np.isfinite(marks[0]).all() and np.isnan(marks[1:]).all()
    # the mark sits one circumradius from the centre, in pixels of the nominal 256-px frame (a few px)
    assert 3.0 < np.hypot(*((marks[0] - uvs[0]) * 256)) < 40.0
    # a mirrored sample's mark is the mirrored scene's mark: the base is on the axis, the corner stays nearest
    mirrored = mirror_spec(box)
    _, want = _target_points([{"spec": mirrored.to_dict()}])
    item = {"image": np.zeros((4, 4, 3), np.uint8), "instruction": box.instruction, "tendons": np.zeros(2, np.float32),
            "anchors": np.zeros((4, 2), np.float32), "actions": np.zeros((15, 2), np.float32),
            "action_mask": np.ones(15, bool), "target_uv": uvs[0], "target_mark": marks[0], "task": "grasping"}
    np.testing.assert_allclose(mirror_sample(item)["target_mark"], want[0], atol=2e-3)
