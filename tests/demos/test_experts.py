"""Experts on real training conditions: n verified successes, distinct, deterministic, and a clear
ExpertPlanError when a condition is impossible (the search gives up within its budget)."""

from __future__ import annotations

import os
from dataclasses import replace

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from spirob.sampling import sample_conditions
from spirob.scene import Task
from swim_demos import sim
from swim_demos.experts.base import (
    ExpertPlanError, check_plan, get_expert, min_distance, min_pairwise_distance,
)
from swim_demos.experts.grasping import GraspingExpert
from swim_demos.experts.packing import PackingExpert, PackingRanges
from swim_demos.experts.reaching import ReachingExpert
from swim_demos.experts.search import SearchConfig
from swim_demos.generate import condition_seed

N_COND = {"packing": 2, "reaching": 3, "grasping": 4}


def _conditions(task: str):
    specs = sample_conditions(task, "train", n=16)
    if task == "grasping":
        # one condition of every target shape (hexagon, star, cylinder, box); known gap: ~30 % of
        # train conditions (mostly stars and boxes, e.g. 0007, 0012) are still not planned
        specs = [specs[i] for i in (0, 3, 6, 15)]
        assert {s.target.shape.value for s in specs} == {
            "hexagonal_prism", "pentagram", "cylinder", "rectangular_prism"}
    return specs[: N_COND[task]]


@pytest.mark.parametrize("task", ["packing", "reaching", "grasping"])
def test_expert_gives_n_distinct_verified_successes(task: str) -> None:
    expert = get_expert(task)
    tmin, tmax = sim.torque_range()
    for spec in _conditions(task):
        # grasping: the generator's own per-condition seed, as benchmarks/experts.py measures it
        rng = np.random.default_rng(condition_seed(0, spec.condition_id) if task == "grasping" else 7)
        seqs = expert.plan(spec, rng, n=4)
        dmin = check_plan(seqs, 4, tmin, tmax, where=f"{task} expert on {spec.condition_id}")
        assert dmin >= min_distance(tmax, tmin)
        for k, s in enumerate(seqs):
            res = sim.rollout(spec, s)
            assert res.success, f"{spec.condition_id} sequence {k}: {res.reason}"
        st = expert.last_search
        assert st is not None and st.accepted >= 4 and st.rollouts >= st.accepted
        assert 0 < st.acceptance_rate <= 1


@pytest.mark.parametrize("task", ["reaching", "grasping"])
def test_expert_is_deterministic_for_a_seed(task: str) -> None:
    spec = _conditions(task)[0]
    a = get_expert(task).plan(spec, np.random.default_rng(3), n=4)
    b = get_expert(task).plan(spec, np.random.default_rng(3), n=4)
    assert len(a) == len(b) == 4
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    c = get_expert(task).plan(spec, np.random.default_rng(4), n=4)
    assert min_pairwise_distance([a[0], c[0]]) > 0 or not np.array_equal(a[1], c[1])


def test_registry_gives_the_three_experts() -> None:
    assert isinstance(get_expert(Task.PACKING), PackingExpert)
    assert isinstance(get_expert(Task.REACHING), ReachingExpert)
    assert isinstance(get_expert(Task.GRASPING), GraspingExpert)


def test_grasp_profiles_release_phase_and_bounds() -> None:
    from swim_demos.experts.base import MAX_STEPS
    from swim_demos.experts.grasping import RELEASE_GATE, GraspProfiles

    fam = GraspProfiles(side=1.0, tau_contact=0.03, tmax=0.15)
    x = np.full(fam.dim, 0.5)
    x[8] = RELEASE_GATE - 0.01
    plain = fam.build(x)
    x[8] = 1.0
    rewrap = fam.build(x)
    np.testing.assert_array_equal(rewrap[: len(plain)], plain)  # same first wrap, then more
    tail = rewrap[len(plain):, 0]
    assert tail[0] < plain[-1, 0] and tail[-1] == pytest.approx(0.15)  # release, wind on to tmax
    rng = np.random.default_rng(0)
    for _ in range(300):
        seq = fam.build(rng.random(fam.dim))
        assert 1 <= len(seq) <= MAX_STEPS and seq.min() >= 0 and seq.max() <= 0.15 + 1e-12


def test_clipped_cocontraction_lift() -> None:
    from swim_demos.experts.search import _lift

    seq = np.array([[0.0, 0.0], [0.14, 0.01]])
    assert _lift(seq, 0.02, 0.15) is None  # would leave the range
    np.testing.assert_allclose(_lift(seq, 0.02, 0.15, clip=True), [[0.02, 0.02], [0.15, 0.03]])


def test_grasping_impossible_target_raises() -> None:
    spec = _conditions("grasping")[0]
    far = replace(spec.target, x=0.02, y=0.25)  # beside the base: no curl of the body wraps it
    spec = replace(spec, objects=(far,)).validate()
    expert = GraspingExpert(SearchConfig(batch=6, max_rollouts=12))
    with pytest.raises(ExpertPlanError, match=spec.condition_id):
        expert.plan(spec, np.random.default_rng(0), n=4)
    assert expert.last_search is not None and expert.last_search.rollouts == 12
    assert expert.last_search.accepted == 0


def test_reaching_impossible_target_raises() -> None:
    spec = _conditions("reaching")[0]
    far = replace(spec.target, x=-0.05, y=-0.24, size=0.02)  # behind the base, beyond the packed body
    spec = replace(spec, objects=(far,)).validate()
    expert = ReachingExpert(SearchConfig(batch=6, max_rollouts=12, early_stop=False))
    with pytest.raises(ExpertPlanError, match="reaching expert"):
        expert.plan(spec, np.random.default_rng(0), n=4)


def test_packing_too_weak_raises() -> None:
    spec = _conditions("packing")[0]
    weak = PackingExpert(PackingRanges(peak=(0.02, 0.05), batch=4, max_rollouts=8))
    with pytest.raises(ExpertPlanError):
        weak.plan(spec, np.random.default_rng(0), n=4)


def test_grasp_branch_tails_hold_or_release_from_the_stall() -> None:
    from swim_demos.experts.grasping import TAIL_HOLDS, TAIL_RELEASES, GraspProfiles

    fam = GraspProfiles(side=-1.0, tau_contact=0.03, tmax=0.15)  # right side: active = column 1
    cmd = np.array([0.02, 0.09])
    tails = fam.tails(cmd)
    assert len(tails) == len(TAIL_HOLDS) + len(TAIL_RELEASES)
    for t in tails:
        assert t.ndim == 2 and t.shape[1] == 2 and t.min() >= 0 and t.max() <= 0.15 + 1e-12
    holds, releases = tails[: len(TAIL_HOLDS)], tails[len(TAIL_HOLDS):]
    np.testing.assert_allclose(holds[0], np.repeat(cmd[None], len(holds[0]), axis=0))  # plain hold
    assert all(h[0, 1] >= cmd[1] for h in holds) and any(h[0, 1] == pytest.approx(0.15) for h in holds)
    for r, (frac, _) in zip(releases, TAIL_RELEASES):
        assert r[0, 1] == pytest.approx(frac * cmd[1]) and r[-1, 1] == pytest.approx(0.15)
        np.testing.assert_allclose(r[:, 0], cmd[0])  # passive drive untouched


def test_search_branches_near_misses_only_when_enabled() -> None:
    spec = _conditions("grasping")[0]
    far = replace(spec.target, x=0.02, y=0.25)  # unwrappable: every rollout fails
    spec = replace(spec, objects=(far,)).validate()
    for threshold, want in ((None, 0), (-np.inf, 2)):
        expert = GraspingExpert(SearchConfig(batch=4, max_rollouts=10, branch_min_score=threshold,
                                             branch_sources=2))
        with pytest.raises(ExpertPlanError):
            expert.plan(spec, np.random.default_rng(0), n=4)
        st = expert.last_search
        assert st.rollouts == 10 and st.extra["branched"] == want
