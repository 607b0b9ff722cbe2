"""The refined grasping expert: where the canonical profiles find no grasp, smooth perturbations
of their best sequences in command space (``SearchConfig.refine_after``, ``knot_noise``)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from spirob.sampling import get_condition
from swim_demos import sim
from swim_demos.experts.base import ExpertPlanError, get_expert
from swim_demos.experts.grasping import (CanonicalGraspingExpert, REFINED_GRASP_SEARCH, RefinedGraspingExpert)
from swim_demos.experts.search import SearchConfig, knot_noise


def test_knot_noise_is_smooth_holds_the_last_command_and_is_reproducible() -> None:
    seq = np.column_stack([np.linspace(0.0, 0.1, 30), np.full(30, 0.02)])
    a = knot_noise(seq, np.random.default_rng(1), 0.03, 5, 80)
    b = knot_noise(seq, np.random.default_rng(1), 0.03, 5, 80)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (80, 2)
    off = a - np.concatenate([seq, np.repeat(seq[-1:], 50, axis=0)])
    assert np.abs(off).max() > 0.0
    # piecewise linear between 5 knots: second differences vanish away from the knots
    knots = np.round(np.linspace(0, 79, 5)).astype(int)
    inner = [t for t in range(1, 79) if all(abs(t - k) > 1 for k in knots)]
    np.testing.assert_allclose(np.diff(off, 2, axis=0)[[t - 1 for t in inner]], 0.0, atol=1e-12)
    assert knot_noise(seq, np.random.default_rng(1), 0.03, 5, 20).shape == (20, 2)  # cut, not padded
    kept = knot_noise(seq, np.random.default_rng(1), 0.03, 5, 80, keep=12)  # a prefix stays as it was
    np.testing.assert_array_equal(kept[:12], seq[:12])
    np.testing.assert_array_equal(kept[12:], a[12:])
    offsets = np.stack([knot_noise(np.zeros((10, 2)), np.random.default_rng(s), 0.03, 10, 10)
                        for s in range(400)])
    assert abs(offsets.std() - 0.03) < 0.003  # the knots' std, at the knots


def test_refine_settings_are_validated_by_name() -> None:
    with pytest.raises(ValueError, match=r"SearchConfig.refine_after: must be in \[0, max_rollouts\), got 96"):
        SearchConfig(refine_after=96).validate()
    with pytest.raises(ValueError, match="SearchConfig.refine_std"):
        SearchConfig(refine_after=10, refine_std=0.0).validate()
    with pytest.raises(ValueError, match="SearchConfig.refine_length: must be in"):
        SearchConfig(refine_length=500).validate()
    assert isinstance(get_expert("grasping", "refined"), RefinedGraspingExpert)
    assert CanonicalGraspingExpert().config.refine_after is None  # the shipped data's expert is unchanged
    assert RefinedGraspingExpert().config.selection == "compact"


def test_refinement_grasps_a_box_the_canonical_profiles_miss() -> None:
    """Test box 52: the canonical search's 120 rollouts find no grasp; with refinement after 60
    the same budget finds one, and the accepted sequence grasps when replayed from reset."""
    spec = get_condition("grasping", "test", 52)
    with pytest.raises(ExpertPlanError):
        CanonicalGraspingExpert().plan(spec, np.random.default_rng(0), n=1)
    expert = RefinedGraspingExpert()
    seq = expert.plan(spec, np.random.default_rng(0), n=1)[0]
    assert expert.last_search.extra["from_refine"] >= 1
    assert expert.last_search.rollouts <= REFINED_GRASP_SEARCH.max_rollouts
    res = sim.rollout(spec, seq)
    assert res.success, res.reason
