"""Condition sampler and instruction templates: counts, reproducibility, disjoint splits, validity."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from spirob.instructions import (HELDOUT_TEMPLATES, TRAIN_TEMPLATES, Phrasing, make_instruction, parse_instruction,
                                 template_of, templates)
from spirob.sampling import (
    DEFAULT_COUNTS,
    DISTRACTOR_COUNT,
    GRASP_REGION,
    OBJECT_GAP,
    PACKING_REGION,
    REACH_REGION,
    body_from_joints,
    body_length,
    condition_key,
    get_condition,
    sample_conditions,
    split_of_cell,
)
from spirob.scene import Colour, Direction, ObjectSpec, Role, SceneSpec, SceneSpecError, Shape, Task
from spirob.success import evaluate

TASKS = list(Task)


@pytest.fixture(scope="module")
def default_sets() -> dict[tuple[Task, str], list[SceneSpec]]:
    return {(t, s): sample_conditions(t, s) for t in TASKS for s in ("train", "test")}


def test_default_counts_match_the_paper(default_sets):
    expected = {("packing", "train"): 18, ("reaching", "train"): 32, ("grasping", "train"): 148,
                ("packing", "test"): 50, ("reaching", "test"): 50, ("grasping", "test"): 100}
    for (task, split), specs in default_sets.items():
        assert len(specs) == expected[(task.value, split)] == DEFAULT_COUNTS[(task, split)]
        assert [s.condition_id for s in specs] == [f"{task.value}-{split}-{i:04d}" for i in range(len(specs))]
        assert all(s.task is task for s in specs)


def test_every_spec_validates_and_round_trips_yaml(default_sets):
    for specs in default_sets.values():
        for spec in specs:
            spec.validate()
            assert SceneSpec.from_dict(__import__("yaml").safe_load(spec.to_yaml())) == spec


def test_reproducible_and_prefix_stable(default_sets):
    again = sample_conditions(Task.GRASPING, "train", n=10)
    assert again == default_sets[(Task.GRASPING, "train")][:10]
    assert get_condition("reaching", "test", 7) == default_sets[(Task.REACHING, "test")][7]
    other = sample_conditions(Task.GRASPING, "train", n=10, seed=1)
    assert all(a != b for a, b in zip(other, again))


def test_splits_are_disjoint_by_cell_across_seeds(default_sets):
    for task in TASKS:
        train_keys = {condition_key(s) for s in default_sets[(task, "train")]}
        train_keys |= {condition_key(s) for s in sample_conditions(task, "train", n=20, seed=5)}
        test_keys = {condition_key(s) for s in default_sets[(task, "test")]}
        assert train_keys and test_keys
        assert not train_keys & test_keys, task
        assert all(split_of_cell(task, k) == "train" for k in train_keys)
        assert all(split_of_cell(task, k) == "test" for k in test_keys)
        train_specs = {s.to_json() for s in default_sets[(task, "train")]}
        assert not train_specs & {s.to_json() for s in default_sets[(task, "test")]}


def test_split_key_survives_yaml_rounding(default_sets):
    for spec in default_sets[(Task.PACKING, "test")][:10]:
        back = SceneSpec.from_dict(__import__("yaml").safe_load(spec.to_yaml()))
        assert condition_key(back) == condition_key(spec)


def test_packing_conditions(default_sets):
    for split in ("train", "test"):
        specs = default_sets[(Task.PACKING, split)]
        dirs = [s.direction for s in specs]
        assert dirs.count(Direction.LEFT) == dirs.count(Direction.RIGHT)  # balanced
        bends = []
        for s in specs:
            q = np.asarray(s.robot.reset_joints)
            assert q.shape == (24,)
            assert np.max(np.abs(np.degrees(q))) <= PACKING_REGION.max_joint_deg + 1e-6
            assert np.max(np.abs(np.diff(np.degrees(q)))) < 6.0  # smooth
            bends.append(math.degrees(q.sum()))
            assert parse_instruction(s.instruction).direction is s.direction
            assert parse_instruction(s.instruction).task is Task.PACKING
            assert not evaluate(s, body_from_joints(q)).success  # the reset pose is no solution
        assert min(bends) < -20 and max(bends) > 20  # starts bent both ways
        assert len({round(b) for b in bends}) > len(bends) // 2


@pytest.mark.parametrize("task", [Task.REACHING, Task.GRASPING])
def test_object_scenes(default_sets, task):
    specs = default_sets[(task, "train")] + default_sets[(task, "test")]
    reg = GRASP_REGION if task is Task.GRASPING else REACH_REGION
    shapes, colours, sides = set(), set(), set()
    straight = body_from_joints(np.zeros(24))
    for s in specs:
        tgt = s.target
        assert tgt is not None and tgt.anchored
        assert DISTRACTOR_COUNT[0] <= len(s.objects) - 1 <= DISTRACTOR_COUNT[1]
        shapes.add(tgt.shape)
        colours.add(tgt.colour)
        sides.add(tgt.y > 0)
        rho = math.hypot(tgt.x, tgt.y) / body_length()
        bearing = math.degrees(math.atan2(abs(tgt.y), tgt.x))
        assert reg.range_frac[0] - 1e-3 <= rho <= reg.range_frac[1] + 1e-3
        assert reg.bearing_deg[0] - 0.1 <= bearing <= reg.bearing_deg[1] + 0.1
        assert reg.size[0] - 1e-4 <= tgt.size <= reg.size[1] + 1e-4
        for i, a in enumerate(s.objects):
            for b in s.objects[i + 1:]:
                assert math.hypot(a.x - b.x, a.y - b.y) >= a.size + b.size + OBJECT_GAP - 1e-3
            if a.role is Role.DISTRACTOR:
                assert (a.shape, a.colour) != (tgt.shape, tgt.colour)  # unambiguous instruction
        parsed = parse_instruction(s.instruction)
        assert (parsed.task, parsed.colour, parsed.shape) == (task, tgt.colour, tgt.shape)
        assert not evaluate(s, straight).success  # nothing is solved at reset
    assert shapes == set(Shape) and colours == set(Colour) and sides == {True, False}
    distractor_shapes = {o.shape for s in specs for o in s.objects if o.role is Role.DISTRACTOR}
    assert distractor_shapes == set(Shape)


def test_heldout_phrasing_uses_unseen_wording():
    train_words = {t.split("{")[0].strip() for task in TASKS for t in TRAIN_TEMPLATES[task]}
    for task in TASKS:
        assert set(TRAIN_TEMPLATES[task]).isdisjoint(HELDOUT_TEMPLATES[task])
        assert len(TRAIN_TEMPLATES[task]) >= 5 and len(HELDOUT_TEMPLATES[task]) >= 3
        specs = sample_conditions(task, "test", n=6, phrasing="heldout")
        for s in specs:
            prefix = re.split(r" (the )?(left|right|red|green|blue)\b", s.instruction)[0]
            assert prefix not in train_words, s.instruction
        base = sample_conditions(task, "test", n=6)
        assert [s.objects for s in specs] == [s.objects for s in base]  # same conditions, new words


def test_every_template_parses_back():
    obj = ObjectSpec(Shape.HEXAGONAL_PRISM, Colour.GREEN, 0.2, 0.1, role=Role.TARGET)
    for task in TASKS:
        for phrasing in ("train", "heldout"):
            for i in range(len(templates(task, phrasing))):
                text = make_instruction(task, direction="right", target=obj, template=i, phrasing=phrasing)
                p = parse_instruction(text)
                assert p.task is task, text
                if task is Task.PACKING:
                    assert p.direction is Direction.RIGHT
                else:
                    assert (p.colour, p.shape) == (Colour.GREEN, Shape.HEXAGONAL_PRISM)
    assert make_instruction("grasping", target=obj) == "grasp the green hexagonal prism"
    assert make_instruction("packing", direction="left") == "curl to the left"


def test_template_of_finds_the_wording_of_every_template():
    """Per-template evaluation tables rely on it: each filled template maps back to itself only."""
    obj = ObjectSpec(Shape.RECTANGULAR_PRISM, Colour.RED, 0.2, 0.1, role=Role.TARGET)
    for task in TASKS:
        for phrasing in Phrasing:
            for i, t in enumerate(templates(task, phrasing)):
                for direction in ("left", "right"):
                    text = make_instruction(task, direction=direction, target=obj, template=i, phrasing=phrasing)
                    assert template_of(text, task) == (phrasing, i, t), text
    assert template_of("grasp the red box please", "grasping") is None  # free text
    assert template_of("curl to the left", "grasping") is None  # another task's wording


def test_bad_arguments_name_the_problem():
    with pytest.raises(ValueError, match="task"):
        sample_conditions("juggling", "train")
    with pytest.raises(ValueError, match="split"):
        sample_conditions("packing", "validation")
    with pytest.raises(ValueError, match="n"):
        sample_conditions("packing", "train", n=-1)
    with pytest.raises(ValueError, match="phrasing"):
        sample_conditions("packing", "train", n=1, phrasing="poetic")
    with pytest.raises(ValueError, match="direction"):
        make_instruction("packing")
    with pytest.raises(ValueError, match="draw"):
        get_condition("grasping", "train", 0, draw=-1)


@pytest.mark.parametrize("task", TASKS)
def test_redraws_keep_the_slot_variables_and_the_split(task):
    """A redraw is a new condition of the same split with the slot's shape (or direction)."""
    first = get_condition(task, "train", 3)
    draws = [get_condition(task, "train", 3, draw=k) for k in (1, 2)]
    assert [d.condition_id for d in draws] == [f"{task.value}-train-0003.d1", f"{task.value}-train-0003.d2"]
    assert draws[0] == get_condition(task, "train", 3, draw=1)  # reproducible
    assert get_condition(task, "train", 3, draw=0) == first  # draw 0 is the slot's own condition
    for d in draws:
        assert split_of_cell(task, condition_key(d)) == "train"
        if task is Task.PACKING:
            assert d.direction == first.direction and d.robot != first.robot
        else:
            assert d.target.shape == first.target.shape and (d.target.x, d.target.y) != (first.target.x, first.target.y)


@pytest.mark.parametrize("task", [Task.REACHING, Task.GRASPING])
def test_confuser_layouts_add_a_same_colour_distractor_and_spare_the_rest(task, default_sets):
    """``confusers``: the coin's first distractor takes the target's colour and another shape;
    a condition the coin spares is exactly the paper's; the target draw comes first, so it mostly
    stays (not always: a layout with no room for the distractors redraws its target), and always
    in a training cell."""
    default = default_sets[(task, "train")]
    all_in = sample_conditions(task, "train", confusers=1.0)
    half = sample_conditions(task, "train", confusers=0.5)
    for spec in all_in:
        first = next(o for o in spec.objects if o.role is Role.DISTRACTOR)
        assert first.colour is spec.target.colour and first.shape is not spec.target.shape, spec.condition_id
    assert sum(c.target == d.target for d, c in zip(default, all_in)) >= 0.9 * len(default)
    assert all(split_of_cell(task, condition_key(c)) == "train" for c in all_in)
    same_colour = sum(any(o.colour is s.target.colour for o in s.objects if o.role is Role.DISTRACTOR)
                      for s in default)
    assert same_colour < len(default)  # the paper's sampler leaves some scenes without one
    spared = [d == h for d, h in zip(default, half)]
    assert 0 < sum(spared) < len(default)
    assert sample_conditions(task, "train", confusers=0.5) == half  # reproducible
    redraw = get_condition(task, "train", 2, draw=1, confusers=1.0)
    first = next(o for o in redraw.objects if o.role is Role.DISTRACTOR)
    assert first.colour is redraw.target.colour and first.shape is not redraw.target.shape


def test_confusers_never_touch_the_test_split_or_packing(default_sets):
    with pytest.raises(ValueError, match="confusers: only training layouts"):
        sample_conditions("reaching", "test", n=2, confusers=0.5)
    for bad in (-0.1, 1.5, "half", True):
        with pytest.raises(ValueError, match="confusers: must be a number in"):
            sample_conditions("reaching", "train", n=1, confusers=bad)
    assert sample_conditions("packing", "train", confusers=1.0) == default_sets[(Task.PACKING, "train")]
    assert sample_conditions("reaching", "test", confusers=0.0) == default_sets[(Task.REACHING, "test")]


def test_with_target_moved_turns_and_moves_only_the_target() -> None:
    spec = sample_conditions("grasping", "train", n=1)[0]
    assert spec.with_target_moved(0.0, 0.0, 0.0) is spec
    moved = spec.with_target_moved(0.1, 0.002, -0.001)
    i = spec.target_index
    t, m = spec.objects[i], moved.objects[i]
    assert (m.yaw - t.yaw, m.x - t.x, m.y - t.y) == pytest.approx((0.1, 0.002, -0.001))
    assert (m.shape, m.size, m.aspect, m.colour) == (t.shape, t.size, t.aspect, t.colour)
    assert [o for k, o in enumerate(moved.objects) if k != i] == [o for k, o in enumerate(spec.objects) if k != i]
    assert moved.instruction == spec.instruction and spec.objects[i].yaw == t.yaw  # the original is untouched
    no_target = dataclasses.replace(spec, objects=tuple(o for o in spec.objects if o is not t))
    with pytest.raises(ValueError, match="needs a target"):
        no_target.with_target_moved(0.1, 0.0, 0.0)
    t = spec.target
    with pytest.raises(SceneSpecError, match="overlaps the robot's rest configuration"):
        spec.with_target_moved(0.0, 0.0, -t.y)  # onto the robot's axis, where the body lies at rest
