"""The ratchet grasping expert: a ramp, then cycles that ease the active drive and pull it on again,
sampled round one canonical ratchet and verified as the float32 sequence a dataset records."""

from __future__ import annotations

import os
from dataclasses import replace

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from spirob.sampling import get_condition
from swim_demos import sim
from swim_demos.experts.base import ExpertPlanError, get_expert
from swim_demos.experts.grasping import (RATCHET_STEPS, RATCHET_X, CanonicalGraspingExpert, RatchetGraspingExpert,
                                         RatchetGraspProfiles)
from swim_demos.generate import condition_seed


def _family(side: float = 1.0) -> RatchetGraspProfiles:
    return RatchetGraspProfiles(side=side, tau_contact=0.03, tmax=0.15)


def test_a_ratchet_eases_and_pulls_on_once_per_cycle() -> None:
    fam = _family()
    for cycles, u in ((1, 0.0), (2, 1 / 3), (3, 2 / 3), (4, 1.0)):
        x = RATCHET_X.copy()
        x[5] = u
        seq = fam.build(x)
        assert seq.shape[1] == 2 and len(seq) <= RATCHET_STEPS
        assert seq.min() >= 0.0 and seq.max() <= 0.15
        active, passive = seq[:, 0], seq[:, 1]  # target on the left: the left drive is the active one
        drops = np.nonzero(np.diff(active) < -1e-9)[0]
        assert len(drops) == cycles, (cycles, drops)
        levels = active[drops]  # the level held before each ease: each cycle pulls on past the last
        assert np.all(np.diff(levels) > 0), levels
        assert np.all(passive[drops + 1] > passive[drops] + 0.05), "the passive drive rises while easing"
    np.testing.assert_array_equal(_family(-1.0).build(RATCHET_X)[:, ::-1], fam.build(RATCHET_X))
    rng = np.random.default_rng(0)
    xs = np.array([fam.sample(rng) for _ in range(400)])
    assert xs.min() >= 0.0 and xs.max() <= 1.0
    assert np.abs(np.median(xs, axis=0) - RATCHET_X).max() < 0.06


def test_the_ratchet_expert_is_chosen_by_name_and_verifies_float32_sequences() -> None:
    """Test cylinder 18: the ratchet search's first success holds with its float64 torques and
    stalls at 189 deg once they are rounded to the float32 a dataset records; verifying the rounded
    candidates (``float32_commands``) returns a sequence that grasps when replayed."""
    expert = get_expert("grasping", "ratchet")
    assert isinstance(expert, RatchetGraspingExpert) and expert.config.float32_commands
    assert expert.config.selection == "compact"
    assert not CanonicalGraspingExpert().config.float32_commands  # the shipped data's search is unchanged
    spec = get_condition("grasping", "test", 18)
    seed = condition_seed(0, spec.condition_id)
    unrounded = RatchetGraspingExpert(replace(expert.config, float32_commands=False))
    (loose,) = unrounded.plan(spec, np.random.default_rng(seed), n=1)
    assert not sim.rollout(spec, loose).success
    (seq,) = expert.plan(spec, np.random.default_rng(seed), n=1)
    assert seq.dtype == np.float32
    res = sim.rollout(spec, seq)
    assert res.success, res.reason


def test_the_ratchet_grasps_a_box_the_canonical_profiles_miss() -> None:
    """Test box 64: the canonical search's 120 rollouts find no grasp; the ratchet's find one."""
    spec = get_condition("grasping", "test", 64)
    seed = condition_seed(0, spec.condition_id)
    with pytest.raises(ExpertPlanError):
        CanonicalGraspingExpert().plan(spec, np.random.default_rng(seed), n=1)
    (seq,) = RatchetGraspingExpert().plan(spec, np.random.default_rng(seed), n=1)
    res = sim.rollout(spec, seq)
    assert res.success, res.reason
    active = seq[:, 0] if seq[:, 0].max() > seq[:, 1].max() else seq[:, 1]
    assert np.any(np.diff(active) < -1e-6), "the grasp eases its drive at least once"
