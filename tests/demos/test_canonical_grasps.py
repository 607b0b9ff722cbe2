"""The canonical grasping expert: no swing or pre-curl, samples near one profile, and the four
demonstrations of a condition chosen as alike as the distinctness threshold allows."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from spirob.sampling import sample_conditions
from swim_demos import sim
from swim_demos.experts.base import (
    check_plan, get_expert, min_distance, select_compact, select_distinct, sequence_distance,
)
from swim_demos.experts.grasping import (
    CANONICAL_X, CanonicalGraspingExpert, CanonicalGraspProfiles, GraspingExpert, GraspProfiles,
)
from swim_demos.experts.search import SearchConfig
from swim_demos.generate import condition_seed


def _mean_pairwise(seqs: list[np.ndarray]) -> float:
    d = [sequence_distance(a, b) for i, a in enumerate(seqs) for b in seqs[i + 1:]]
    return float(np.mean(d))


def test_compact_selection_keeps_the_threshold_and_stays_together() -> None:
    # ten constant sequences at 0, 0.01, ..., 0.09 N m: four at least 0.015 apart
    cands = [np.full((10, 2), 0.01 * k) for k in range(10)]
    thr = 0.015
    compact = select_compact(cands, 4, thr)
    diverse = select_distinct(cands, 4, thr)
    assert compact is not None and diverse is not None
    for chosen in (compact, diverse):
        pairs = [sequence_distance(cands[i], cands[j]) for i in chosen for j in chosen if i < j]
        assert min(pairs) >= thr
    assert compact == [0, 2, 4, 6]  # from the earliest, the nearest that keeps the threshold
    assert _mean_pairwise([cands[i] for i in compact]) < _mean_pairwise([cands[i] for i in diverse])
    assert select_compact(cands, 4, 0.05) is None  # only 0, 4 and 8 are that far apart
    assert select_compact(cands[:3], 4, 0.0) is None


def test_selection_is_validated_by_name() -> None:
    with pytest.raises(ValueError, match="SearchConfig.selection: must be one of diverse, compact, got 'tight'"):
        SearchConfig(selection="tight").validate()
    assert CanonicalGraspingExpert().config.selection == "compact"
    assert GraspingExpert().config.selection == "diverse"
    assert isinstance(get_expert("grasping", "canonical"), CanonicalGraspingExpert)


def test_canonical_profiles_never_swing_and_sample_near_the_canonical_profile() -> None:
    fam = CanonicalGraspProfiles(side=1.0, tau_contact=0.03, tmax=0.15)
    plain = GraspProfiles(side=1.0, tau_contact=0.03, tmax=0.15)
    x = CANONICAL_X.copy()
    x[0], x[2] = 1.0, 1.0  # the strongest swing and pre-curl the family has
    assert np.array_equal(fam.build(x), fam.build(CANONICAL_X))
    assert not np.array_equal(plain.build(x), plain.build(CANONICAL_X))  # the default family swings
    rng = np.random.default_rng(0)
    xs = np.array([fam.sample(rng) for _ in range(400)])
    assert xs.min() >= 0.0 and xs.max() <= 1.0
    assert np.abs(np.median(xs, axis=0) - CANONICAL_X).max() < 0.06  # clipping moves the 0 / 1 ends a little


def _grasp_specs(n: int = 6):
    return sample_conditions("grasping", "train", n=n)


def test_canonical_expert_plans_verified_grasps_more_alike_than_the_default() -> None:
    tmin, tmax = sim.torque_range()
    spread = {"canonical": [], "default": []}
    for spec in _grasp_specs():
        rng_seed = condition_seed(0, spec.condition_id)
        seqs = CanonicalGraspingExpert().plan(spec, np.random.default_rng(rng_seed), n=4)
        assert check_plan(seqs, 4, tmin, tmax, where=spec.condition_id) >= min_distance(tmax, tmin)
        for k, s in enumerate(seqs):
            assert s.dtype == np.float32
            res = sim.rollout(spec, s)  # open-loop replay in a fresh env
            assert res.success, f"{spec.condition_id} sequence {k}: {res.reason}"
        spread["canonical"].append(_mean_pairwise(seqs))
        spread["default"].append(_mean_pairwise(GraspingExpert().plan(spec, np.random.default_rng(rng_seed), n=4)))
    assert np.mean(spread["canonical"]) < np.mean(spread["default"]), spread


def test_the_search_chooses_with_the_configured_selection() -> None:
    """The same canonical search, the same random stream: choosing the four compactly gives four
    that are more alike than choosing them far apart (the search reads ``selection``)."""
    from dataclasses import replace

    compact, diverse = [], []
    for spec in _grasp_specs(4):
        seed = condition_seed(0, spec.condition_id)
        expert = CanonicalGraspingExpert()
        compact.append(_mean_pairwise(expert.plan(spec, np.random.default_rng(seed), n=4)))
        far = CanonicalGraspingExpert(replace(expert.config, selection="diverse"))
        diverse.append(_mean_pairwise(far.plan(spec, np.random.default_rng(seed), n=4)))
    assert all(c <= d + 1e-12 for c, d in zip(compact, diverse)), (compact, diverse)
    assert sum(compact) < sum(diverse), (compact, diverse)
