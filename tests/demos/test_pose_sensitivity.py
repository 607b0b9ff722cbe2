"""``scripts/pose_sensitivity.py``: grasping demonstrations replayed on the target turned and moved."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import json
import math

import numpy as np
import pytest
from script_helpers import load_script

from spirob.sampling import sample_conditions
from swim_demos.experts.grasping import CanonicalGraspingExpert
from swim_demos.generate import condition_seed
from swim_demos.sim import rollout


def test_replays_grasp_as_shown_and_not_on_a_target_moved_away(tmp_path, capsys):
    spec = sample_conditions("grasping", "train", n=1)[0]
    seqs = CanonicalGraspingExpert().plan(spec, np.random.default_rng(condition_seed(0, spec.condition_id)), n=2)
    folder = tmp_path / "data" / "conditions" / spec.condition_id
    folder.mkdir(parents=True)
    (folder / "condition.json").write_text(json.dumps({
        "status": "ok", "spec": spec.to_dict(), "commands": [np.asarray(s, float).tolist() for s in seqs]}))
    # a failed slot is skipped, not replayed
    (tmp_path / "data" / "conditions" / "grasping-train-0001").mkdir()
    (tmp_path / "data" / "conditions" / "grasping-train-0001" / "condition.json").write_text(
        json.dumps({"status": "failed", "spec": spec.to_dict(), "commands": []}))
    mod = load_script("pose_sensitivity")
    assert mod.main(["--data", str(tmp_path / "data"), "--turns", "25", "--shifts", "60"]) == 0
    out = capsys.readouterr().out
    shape = spec.target.shape.value
    # the turned target replayed directly: the script's share must be the same
    turned = spec.with_target_moved(math.radians(25), 0.0, 0.0)
    share = np.mean([rollout(turned, s).success for s in seqs])
    # as demonstrated, both grasp; 6 cm towards the robot's axis the target would stand in the
    # body: reported and skipped, so the shift's share is the other side's alone
    t = spec.target
    b = math.atan2(t.y, t.x) + math.pi / 2
    away = spec.with_target_moved(0.0, 0.06 * math.cos(b), 0.06 * math.sin(b))
    share_away = np.mean([rollout(away, s).success for s in seqs])
    assert f"| {shape}: demonstrations that grasp | 1 | 1.00 | {share:.2f} | {share_away:.2f} |" in out, out
    assert f"skipped (the move leaves no valid scene): {spec.condition_id} shift -60" in out
    assert "overlaps the robot's rest configuration" in out
    assert mod.main(["--data", str(tmp_path / "data"), "--shape", "cylinder", "--turns", ""]) == 1
    assert "no demonstrated grasping conditions matched" in capsys.readouterr().err


def test_bad_arguments_name_the_problem(tmp_path, capsys):
    mod = load_script("pose_sensitivity")
    with pytest.raises(SystemExit):
        mod.main(["--data", str(tmp_path)])
    assert "not a demonstration dataset (no conditions/)" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        mod.main(["--data", str(tmp_path), "--turns", "5,x"])
    assert "expected comma-separated numbers, got '5,x'" in capsys.readouterr().err


def test_command_perturbations_are_replayed_and_refined_conditions_get_their_own_row(tmp_path, capsys):
    """``--command-trials 2``: each demonstration held 10 steps longer, then under the same two
    perturbations the robust expert draws; a condition whose grasps came from refinement is
    reported apart, so the shares of both rows are checked against direct replays."""
    from swim_demos.experts.search import SearchConfig, perturbations
    from swim_demos.sim import torque_range

    specs = sample_conditions("grasping", "train", n=2)
    expert = CanonicalGraspingExpert()
    data = tmp_path / "data" / "conditions"
    planned = {}
    for k, spec in enumerate(specs):
        seqs = expert.plan(spec, np.random.default_rng(condition_seed(0, spec.condition_id)), n=1)
        planned[spec.condition_id] = seqs
        (data / spec.condition_id).mkdir(parents=True)
        (data / spec.condition_id / "condition.json").write_text(json.dumps({
            "status": "ok", "spec": spec.to_dict(), "commands": [np.asarray(s, float).tolist() for s in seqs],
            "search": {"extra": {"from_refine": k}}}))  # the second one counts as refined
    mod = load_script("pose_sensitivity")
    assert mod.main(["--data", str(tmp_path / "data"), "--turns", "", "--shifts", "", "--command-trials", "2"]) == 0
    out = capsys.readouterr().out
    assert "| held 10 steps longer | commands perturbed (2 each) |" in out, out
    tmin, tmax = torque_range()
    draws = perturbations(SearchConfig(robust_trials=2), np.random.default_rng(0))
    for k, spec in enumerate(specs):
        seq = np.asarray(planned[spec.condition_id][0], np.float64)
        longer = np.concatenate([seq, np.repeat(seq[-1:], 10, axis=0)])
        held = float(rollout(spec, longer).success)
        perturbed = np.mean([rollout(spec, np.clip(g * longer + z[:len(longer)], tmin, tmax)).success for g, z in draws])
        label = spec.target.shape.value + (" (refined)" if k else "")
        assert f"| {label}: demonstrations that grasp | 1 | 1.00 | {held:.2f} | {perturbed:.2f} |" in out, (label, out)
    with pytest.raises(SystemExit):
        mod.main(["--data", str(tmp_path / "data"), "--command-trials", "-1"])
    assert "--command-trials must be >= 0, got -1" in capsys.readouterr().err
