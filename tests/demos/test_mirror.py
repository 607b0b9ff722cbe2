"""Mirrored demonstrations are exact: replayed in the mirrored scene they reproduce the flipped
frames and swapped tendons, and no mirror may land in a test-split cell."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from spirob.sampling import condition_key, get_condition, split_of_cell
from spirob.scene import Task
from swim_demos.mirror import MirroredDemos, mirror_instruction, mirror_sample, mirror_spec


def test_instruction_sides_swap_and_nothing_else_changes():
    assert mirror_instruction("curl to the left") == "curl to the right"
    assert mirror_instruction("Roll up to the Right side") == "Roll up to the Left side"
    assert mirror_instruction("coil LEFTWARDS") == "coil RIGHTWARDS"
    assert mirror_instruction("grasp the green hexagonal prism") == "grasp the green hexagonal prism"
    assert mirror_instruction("go to the bright red box") == "go to the bright red box"  # no "right" inside words


@pytest.mark.parametrize("task,index", [("grasping", 3), ("packing", 1)])
def test_mirrored_commands_in_the_mirrored_scene_replay_the_flipped_episode(task, index):
    pytest.importorskip("mujoco")
    from spirob.env import SpiRobEnv

    spec = get_condition(task, "train", index)
    mir = mirror_spec(spec)
    if task == "packing":
        assert mir.direction != spec.direction and mir.instruction != spec.instruction
    else:
        assert [o.y for o in mir.objects] == [-o.y for o in spec.objects]
    rng = np.random.default_rng(0)
    cmds = rng.uniform(0.0, 0.15, size=(15, 2))
    a, b = SpiRobEnv(), SpiRobEnv()
    oa, ob = a.reset(spec), b.reset(mir)
    for t in range(len(cmds) + 1):
        np.testing.assert_allclose(ob.tendon_lengths, oa.tendon_lengths[::-1], atol=1e-6)
        np.testing.assert_allclose(ob.anchors[:, 0], 1 - oa.anchors[:, 0], atol=1e-4)
        np.testing.assert_allclose(ob.anchors[:, 1], oa.anchors[:, 1], atol=1e-4)
        diff = np.abs(ob.image.astype(int) - oa.image[:, ::-1].astype(int))
        assert diff.mean() < 0.5 and np.mean(diff > 40) < 0.002, (t, diff.mean())
        if t < len(cmds):
            oa, ob = a.step(cmds[t]), b.step(cmds[t][::-1])
    assert np.abs(oa.tendon_lengths - ob.tendon_lengths).max() > 1e-3  # the commands did bend the body
    a.close(), b.close()


def test_mirror_sample_flips_every_image_space_label():
    img = np.zeros((4, 6, 3), np.uint8)
    img[1, 0] = 9
    item = {"image": img, "instruction": "curl to the left", "tendons": np.array([1.0, 2.0], np.float32),
            "anchors": np.array([[0.1, 0.2]] * 4, np.float32), "actions": np.array([[0.0, 1.0]] * 15, np.float32),
            "action_mask": np.ones(15, bool), "target_uv": np.array([0.25, 0.5], np.float32), "task": "packing"}
    m = mirror_sample(item)
    assert m["image"][1, 5, 0] == 9 and item["image"][1, 0, 0] == 9
    assert m["tendons"].tolist() == [2.0, 1.0] and m["actions"][0].tolist() == [1.0, 0.0]
    assert m["anchors"][0].tolist() == pytest.approx([0.9, 0.2]) and m["target_uv"].tolist() == [0.75, 0.5]
    assert m["instruction"] == "curl to the right" and item["instruction"] == "curl to the left"


class _Base:
    """The parts of a DemoDataset that MirroredDemos reads: episodes with specs, samples by index."""

    def __init__(self, specs):
        self.episodes = [{"spec": s.to_dict(), "length": 3, "episode_id": s.condition_id, "task": s.task.value}
                         for s in specs]
        self._starts = [3 * i for i in range(len(specs) + 1)]
        self.stats = {"commands": {"q01": [0.0, 0.01], "q99": [0.14, 0.15], "min": [0.0, 0.0], "max": [0.15, 0.15],
                                   "mean": [0.04, 0.06], "std": [0.03, 0.03]}}
        self.fingerprint, self.horizon = "abc", 15

    def __len__(self):
        return self._starts[-1]

    def __getitem__(self, i):
        ep = i // 3
        return {"image": np.zeros((2, 2, 3), np.uint8), "instruction": self.episodes[ep]["spec"]["instruction"],
                "tendons": np.array([ep, -ep], np.float32), "anchors": np.zeros((4, 2), np.float32),
                "actions": np.zeros((15, 2), np.float32), "action_mask": np.ones(15, bool), "task": "reaching"}


def test_mirrors_in_test_cells_are_dropped_and_the_rest_are_served():
    specs = [get_condition("reaching", "train", i) for i in range(12)]
    m = MirroredDemos(_Base(specs))
    in_test = [split_of_cell(Task.REACHING, condition_key(mirror_spec(s))) == "test" for s in specs]
    assert 0 < sum(in_test) < len(specs)  # both cases occur in these 12 conditions
    assert m.dropped == [s.condition_id for s, t in zip(specs, in_test) if t]
    assert m.kept == [i for i, t in enumerate(in_test) if not t]
    assert len(m) == 3 * len(specs) + 3 * len(m.kept) and m.fingerprint == "abc+mirror"
    last = m[len(m) - 1]  # the last mirrored sample is episode kept[-1], tendons swapped
    assert last["tendons"].tolist() == [-m.kept[-1], m.kept[-1]]
    assert m.stats["commands"]["q01"] == [0.0, 0.0] and m.stats["commands"]["q99"] == [0.15, 0.15]
    assert m.stats["commands"]["mean"] == pytest.approx([0.05, 0.05])
    with pytest.raises(IndexError):
        m[len(m)]


def test_mirrored_samples_keep_their_step_in_the_episode():
    specs = [get_condition("reaching", "train", i) for i in range(12)]
    base = _Base(specs)
    base.sample_steps = lambda: np.tile(np.arange(3), len(specs))
    m = MirroredDemos(base)
    steps = m.sample_steps()
    assert len(steps) == len(m) and steps.tolist() == [0, 1, 2] * (len(specs) + len(m.kept))


def test_a_mirrored_correction_starts_at_its_start_step():
    """A corrective episode (``start_step`` 8, swim_demos.corrections) keeps its clock in the mirror."""
    specs = [get_condition("reaching", "train", i) for i in range(12)]
    base = _Base(specs)
    for e in base.episodes:
        e["start_step"] = 8
    base.sample_steps = lambda: np.tile(np.arange(8, 11), len(specs))
    m = MirroredDemos(base)
    assert m.sample_steps()[len(base):].tolist() == [8, 9, 10] * len(m.kept)


def test_start_weighting_reaches_only_the_named_tasks_originals_and_mirrors():
    """``train.start_tasks``: a grasping start keeps weight 1 when only reaching starts are weighted,
    in the original and the mirrored half of the dataset alike."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "policy"))
    from policy_helpers import tiny_config

    from swim_vla.train import sample_weights

    specs = [get_condition("reaching", "train", i) for i in range(6)] + \
        [get_condition("grasping", "train", i) for i in range(6)]
    base = _Base(specs)
    base.sample_steps = lambda: np.tile(np.arange(3), len(specs))
    base.sample_tasks = lambda: np.repeat([s.task.value for s in specs], 3)
    m = MirroredDemos(base)
    tasks = m.sample_tasks()
    assert len(tasks) == len(m)
    assert tasks[len(base):].tolist() == [specs[ep].task.value for ep in m.kept for _ in range(3)]
    assert {"reaching", "grasping"} <= set(tasks[len(base):].tolist())  # both tasks have kept mirrors
    w = sample_weights(m, tiny_config("swim_vla", **{"train.start_weight": 5.0, "train.start_steps": 2,
                                                    "train.start_tasks": ["reaching"]}))
    want = [5.0 if (t == "reaching" and k < 2) else 1.0 for t, k in zip(tasks, m.sample_steps())]
    assert w.tolist() == want and 5.0 in want
    both = sample_weights(m, tiny_config("swim_vla", **{"train.start_weight": 5.0, "train.start_steps": 2}))
    assert both.tolist() == [5.0 if k < 2 else 1.0 for k in m.sample_steps()]  # default: every task
