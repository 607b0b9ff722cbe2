"""The closed-loop grasping expert: its controller's phases follow the state it is fed, its plans
are distinct verified grasps that replay open-loop, and it is chosen by name where datasets are made."""

from __future__ import annotations

import os
from dataclasses import replace

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from spirob.sampling import sample_conditions
from swim_demos import sim
from swim_demos.experts.base import (
    ExpertPlanError, ExpertUnavailable, check_plan, expert_variants, get_expert, min_distance,
)
from swim_demos.experts.wrap_feedback import DIM, MAX_RELEASES, FeedbackGraspingExpert, WrapController
from swim_demos.generate import GenerateConfig, condition_seed

TMAX = 0.15


def _controller(**fixed: float) -> WrapController:
    """Parameters at 0.5 except the given ones (names are the x indices: x0=..)."""
    x = np.full(DIM, 0.5)
    for k, v in fixed.items():
        x[int(k[1:])] = v
    return WrapController(x, side=1.0, tmax=TMAX)


def test_controller_ramps_fast_until_contact_then_slower() -> None:
    c = _controller(x0=0.0)  # no swing
    assert c.phase == "free"
    u1, u2 = c.command(0.0, 0), c.command(0.0, 0)
    assert u1[1] == pytest.approx(c.cocontraction, abs=1e-7)  # passive (right) drive: co-contraction only
    assert u2[0] - u1[0] == pytest.approx(c.approach_rate, rel=1e-5)
    c.command(0.0, 1)  # first contact: the wrap phase starts
    assert c.phase == "wrap"
    before = c.active
    c.command(40.0, 2)
    assert c.active - before == pytest.approx(c.wrap_rate) and c.wrap_rate < c.approach_rate


def test_controller_releases_at_a_stall_and_rewraps() -> None:
    c = _controller(x0=0.0, x6=0.5, x7=0.5)
    c.command(0.0, 1)  # touching from the first step
    wraps = [100.0 + 20 * k for k in range(5)] + [200.0] * 30  # grows, then stalls at 200 deg
    phases = []
    for w in wraps:
        c.command(w, 3)
        phases.append(c.phase)
        if c.phase == "release":
            break
    assert phases[-1] == "release" and "release" not in phases[:5]  # not while the wrap grew
    peak = c._peak
    u = c.command(200.0, 3)
    assert u[0] == pytest.approx(c.release_level * peak, abs=1e-6)
    for _ in range(c.release_steps):
        c.command(200.0, 3)
    assert c.phase == "rewrap"


def test_controller_releases_at_most_max_releases_times_and_mirrors_for_the_right() -> None:
    c = _controller(x0=0.0, x3=1.0, x8=1.0)
    c.command(0.0, 1)
    for _ in range(400):
        c.command(250.0, 3)  # a wrap that never grows
    assert c.releases == MAX_RELEASES
    right = WrapController(np.full(DIM, 0.5), side=-1.0, tmax=TMAX)
    left = WrapController(np.full(DIM, 0.5), side=1.0, tmax=TMAX)
    for _ in range(12):
        np.testing.assert_allclose(right.command(0.0, 0), left.command(0.0, 0)[::-1])
    with pytest.raises(ValueError, match="expected 10 parameters"):
        WrapController(np.zeros(3), side=1.0, tmax=TMAX)


def _grasp_specs():
    specs = sample_conditions("grasping", "train", n=16)
    return [specs[i] for i in (0, 3, 6, 15)]  # hexagon, star, cylinder, box


def test_feedback_expert_plans_distinct_grasps_that_replay_open_loop() -> None:
    tmin, tmax = sim.torque_range()
    planned = 0
    for spec in _grasp_specs():
        expert = FeedbackGraspingExpert()
        try:
            seqs = expert.plan(spec, np.random.default_rng(condition_seed(0, spec.condition_id)), n=4)
        except ExpertPlanError:
            continue
        planned += 1
        assert check_plan(seqs, 4, tmin, tmax, where=spec.condition_id) >= min_distance(tmax, tmin)
        for k, s in enumerate(seqs):
            assert s.dtype == np.float32
            res = sim.rollout(spec, s)  # open-loop replay in a fresh env
            assert res.success, f"{spec.condition_id} sequence {k}: {res.reason}"
        st = expert.last_search
        assert st.accepted >= 4 and st.rollouts >= st.accepted and st.extra["controller"] == "wrap_feedback"
    assert planned >= 3  # measured: all four plan (in 7, 23, 6 and 59 rollouts)


def test_feedback_expert_is_deterministic_and_continues_a_prefix() -> None:
    spec = _grasp_specs()[0]
    a = FeedbackGraspingExpert().plan(spec, np.random.default_rng(3), n=2)
    b = FeedbackGraspingExpert().plan(spec, np.random.default_rng(3), n=2)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    prefix = np.asarray(a[0][:6], np.float64)  # what a policy might have executed
    (cont,) = FeedbackGraspingExpert().plan(spec, np.random.default_rng(5), n=1, prefix=prefix)
    np.testing.assert_array_equal(cont[:6], prefix.astype(np.float32))
    assert np.abs(cont[6] - cont[5]).max() < 0.04  # it takes over the held drive, no jump
    assert sim.rollout(spec, cont).success


def test_feedback_expert_gives_up_on_an_impossible_target() -> None:
    spec = _grasp_specs()[0]
    far = replace(spec.target, x=0.02, y=0.25)  # beside the base: no curl of the body wraps it
    spec = replace(spec, objects=(far,)).validate()
    expert = FeedbackGraspingExpert(max_rollouts=5)
    with pytest.raises(ExpertPlanError, match="feedback grasping expert found 0"):
        expert.plan(spec, np.random.default_rng(0), n=4)
    assert expert.last_search.rollouts == 5 and expert.last_search.accepted == 0


def test_expert_variants_are_chosen_by_name_and_checked() -> None:
    assert expert_variants("grasping") == ("default", "feedback", "canonical", "robust", "pose_robust", "refined",
                                          "ratchet")
    assert expert_variants("packing") == ("default",)
    assert isinstance(get_expert("grasping", "feedback"), FeedbackGraspingExpert)
    with pytest.raises(ExpertUnavailable, match="no expert 'feedback' for task 'reaching'"):
        get_expert("reaching", "feedback")
    cfg = GenerateConfig(out="x", experts={"grasping": "feedback"}).validate()
    assert cfg.identity()["experts"] == {"grasping": "feedback"} and cfg.expert_of("reaching") == "default"
    assert "experts" not in GenerateConfig(out="x", experts={"grasping": "default"}).validate().identity()
    with pytest.raises(ValueError, match="experts.grasping: unknown expert 'closed'"):
        GenerateConfig(out="x", experts={"grasping": "closed"}).validate()
    with pytest.raises(ValueError, match="experts: unknown task 'stacking'"):
        GenerateConfig(out="x", experts={"stacking": "feedback"}).validate()


def test_cli_names_a_bad_expert_option(tmp_path) -> None:
    import subprocess
    import sys

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "swim_flow.cli", "demos", "generate", "--out",
                               str(tmp_path / "d"), *args], capture_output=True, text=True, timeout=120)

    r = run("--expert", "grasping")
    assert r.returncode == 2 and "expected TASK=NAME" in r.stderr
    r = run("--expert", "grasping=closed", "--task", "grasping", "--conditions", "1")
    assert r.returncode == 2 and "unknown expert 'closed'" in r.stderr
    assert not (tmp_path / "d" / "conditions").exists()


def test_a_feedback_dataset_replays_reports_its_expert_and_refuses_a_default_resume(tmp_path, capsys) -> None:
    import json

    from spirob.scene import SceneSpec
    from swim_demos import format as fmt
    from swim_demos.cli import main
    from swim_demos.dataset import DemoDataset
    from swim_demos.writer import completed_conditions

    out = tmp_path / "fb"
    args = ["demos", "generate", "--out", str(out), "--task", "grasping", "--conditions", "1",
            "--workers", "1", "--expert", "grasping=feedback", "--no-progress"]
    assert main(args) == 0
    manifest = json.loads((out / fmt.MANIFEST).read_text())
    assert manifest["generation"]["identity"]["experts"] == {"grasping": "feedback"}
    ds = DemoDataset(out)
    (meta,) = completed_conditions(out).values()
    spec = SceneSpec.from_dict(meta["spec"])
    assert len(ds.episodes) == 4
    for i, e in enumerate(ds.episodes):
        assert e["expert"]["search"]["extra"]["controller"] == "wrap_feedback"
        assert sim.rollout(spec, ds.episode_arrays(i)["commands"]).success
    rep = tmp_path / "rep"
    assert main(["demos", "report", str(out), "--out", str(rep), "--test-conditions", "1", "--workers", "1"]) == 0
    (test,) = json.loads((rep / "expert_test.json").read_text())
    assert test["expert"] == "feedback" and test["n"] == 1
    capsys.readouterr()
    assert main(args[:-3] + ["--no-progress"]) == 2  # the same folder with the default expert
    assert "was generated with" in capsys.readouterr().err
