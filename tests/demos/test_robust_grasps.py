"""The robust grasping expert: of a condition's successes, the four that still grasp when their
commands are perturbed the way an imitation errs (``SearchConfig.robust_trials``)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from dataclasses import replace

import numpy as np
import pytest

from spirob.sampling import sample_conditions
from swim_demos import sim
from swim_demos.experts.base import SearchStats, check_plan, get_expert, min_distance, sequence_distance
from swim_demos.experts.grasping import CanonicalGraspingExpert, RobustGraspingExpert, grasp_score
from swim_demos.experts.search import SearchConfig, float32_top, perturbations, robustness, select_robust
from swim_demos.generate import condition_seed


def test_robust_selection_takes_the_most_robust_that_keep_the_threshold() -> None:
    cands = [np.full((10, 2), 0.01 * k) for k in range(10)]
    rates = np.array([0.1, 0.9, 0.2, 1.0, 0.95, 0.3, 0.5, 0.8, 0.0, 0.6])
    chosen = select_robust(cands, rates, 3, 0.015)
    assert chosen is not None
    assert chosen[0] == 3  # the most robust first
    pairs = [sequence_distance(cands[i], cands[j]) for i in chosen for j in chosen if i < j]
    assert min(pairs) >= 0.015
    # 4 (0.95) is too near 3; 1 (0.9) and 7 (0.8) are the next most robust far enough
    assert sorted(chosen) == [1, 3, 7]
    assert select_robust(cands, rates, 4, 0.05) is None  # only three are that far apart
    assert select_robust(cands[:2], rates[:2], 3, 0.0) is None


def test_robust_settings_are_validated_by_name() -> None:
    with pytest.raises(ValueError, match="SearchConfig.robust_trials: must be >= 0, got -1"):
        SearchConfig(robust_trials=-1).validate()
    with pytest.raises(ValueError, match="SearchConfig.robust_pool: must be >= 1, got 0"):
        SearchConfig(robust_trials=4, robust_pool=0).validate()
    with pytest.raises(ValueError, match="robust_rho in"):
        SearchConfig(robust_rho=1.0).validate()
    assert isinstance(get_expert("grasping", "robust"), RobustGraspingExpert)
    assert RobustGraspingExpert().config.robust_trials > 0
    assert CanonicalGraspingExpert().config.robust_trials == 0  # the shipped data's expert is unchanged


def test_perturbations_are_reproducible_and_have_the_configured_size() -> None:
    cfg = SearchConfig(robust_trials=200, robust_noise=0.01, robust_rho=0.8, robust_gain=0.05)
    a = perturbations(cfg, np.random.default_rng(3))
    b = perturbations(cfg, np.random.default_rng(3))
    assert len(a) == 200
    assert all(ga == gb and np.array_equal(na, nb) for (ga, na), (gb, nb) in zip(a, b))
    gains = np.array([g for g, _ in a])
    noise = np.stack([n for _, n in a])  # (200, steps, 2)
    assert abs(gains.std() - 0.05) < 0.01 and abs(gains.mean() - 1.0) < 0.01
    assert abs(noise.std() - 0.01) < 0.001  # stationary AR(1): the std is robust_noise at every step
    lag1 = np.mean(noise[:, 1:] * noise[:, :-1]) / np.mean(noise ** 2)
    assert abs(lag1 - 0.8) < 0.03
    quiet = perturbations(replace(cfg, robust_noise=0.0, robust_gain=0.0, robust_trials=2), np.random.default_rng(0))
    assert all(g == 1.0 and not n.any() for g, n in quiet)


def _spec():
    return sample_conditions("grasping", "train", n=1)[0]


def _planned():
    """The first training condition, its four canonical grasps, the physics env and the drive limits."""
    spec = _spec()
    seqs = CanonicalGraspingExpert().plan(spec, np.random.default_rng(condition_seed(0, spec.condition_id)), n=4)
    env = sim.physics_env()
    tmin, tmax = sim.torque_range(env)
    return spec, seqs, env, (tmin, float32_top(tmin, tmax))


def test_robustness_counts_the_perturbed_replays_that_still_grasp() -> None:
    spec, seqs, env, limits = _planned()
    stats = SearchStats()
    quiet = SearchConfig(robust_trials=3, robust_noise=0.0, robust_gain=0.0)
    assert robustness(seqs, env, spec, grasp_score, quiet, np.random.default_rng(0), None, 0, limits,
                      stats).tolist() == [1.0] * 4  # unperturbed replays of verified grasps all grasp
    assert stats.extra["robust_rollouts"] == 12
    # drives scaled to a fifth by the gain's draw: no wrap at all
    weak = [(0.2, np.zeros((200, 2)))] * 3
    import swim_demos.experts.search as search

    orig = search.perturbations
    search.perturbations = lambda cfg, rng, steps=200: weak
    try:
        rates = robustness(seqs, env, spec, grasp_score, quiet, np.random.default_rng(0), None, 0, limits, stats)
    finally:
        search.perturbations = orig
    assert rates.tolist() == [0.0] * 4


def test_robust_expert_plans_verified_grasps_more_robust_than_its_pool() -> None:
    tmin, tmax = sim.torque_range()
    gains = []
    for spec in sample_conditions("grasping", "train", n=3):
        expert = RobustGraspingExpert()
        seqs = expert.plan(spec, np.random.default_rng(condition_seed(0, spec.condition_id)), n=4)
        assert check_plan(seqs, 4, tmin, tmax, where=spec.condition_id) >= min_distance(tmax, tmin)
        for k, s in enumerate(seqs):
            assert sim.rollout(spec, s).success, f"{spec.condition_id} sequence {k}"
        extra = expert.last_search.extra
        # the search went on past four successes to the pool the robust choice asks for
        assert extra["robust_pool"] == extra["successes"] >= expert.config.robust_pool
        assert extra["robust_rollouts"] == extra["robust_pool"] * expert.config.robust_trials
        gains.append(extra["robust_chosen_mean"] - extra["robust_pool_mean"])
    assert min(gains) >= 0.0 and max(gains) > 0.0, gains


# ----- the target's pose in the robust replays (``robust_yaw_deg`` / ``robust_shift``) -----------

def test_pose_perturbations_are_off_by_default_and_sized_when_on() -> None:
    from swim_demos.experts.search import pose_perturbations

    rng = np.random.default_rng(5)
    assert pose_perturbations(SearchConfig(), rng, 3) == [(0.0, 0.0, 0.0)] * 3
    assert rng.standard_normal() == np.random.default_rng(5).standard_normal()  # rng untouched when off
    cfg = SearchConfig(robust_yaw_deg=5.0, robust_shift=0.002)
    poses = np.array(pose_perturbations(cfg, np.random.default_rng(1), 4000))
    assert np.degrees(poses[:, 0]).std() == pytest.approx(5.0, rel=0.05)
    assert poses[:, 1:].std(axis=0) == pytest.approx([0.002, 0.002], rel=0.05)
    assert pose_perturbations(cfg, np.random.default_rng(1), 5) == pose_perturbations(cfg, np.random.default_rng(1), 5)
    with pytest.raises(ValueError, match="robust_yaw_deg / robust_shift: must be >= 0"):
        SearchConfig(robust_yaw_deg=-1.0).validate()


def test_robustness_replays_on_the_moved_target() -> None:
    import swim_demos.experts.search as search

    spec, seqs, env, limits = _planned()
    quiet = SearchConfig(robust_trials=2, robust_noise=0.0, robust_gain=0.0)
    orig = search.pose_perturbations
    t = spec.target
    away = 0.06 / np.hypot(t.x, t.y)  # the target 6 cm further out: the body wraps round nothing
    search.pose_perturbations = lambda cfg, rng, k: [(0.0, away * t.x, away * t.y)] * k
    try:
        rates = robustness(seqs, env, spec, grasp_score, quiet, np.random.default_rng(0), None, 0, limits,
                           SearchStats())
    finally:
        search.pose_perturbations = orig
    assert rates.tolist() == [0.0] * 4
    assert robustness(seqs, env, spec, grasp_score, quiet, np.random.default_rng(0), None, 0, limits,
                      SearchStats()).tolist() == [1.0] * 4  # and back where it was, every grasp grasps


def test_pose_robust_expert_is_the_robust_one_with_the_pose_perturbed() -> None:
    from swim_demos.experts.grasping import PoseRobustGraspingExpert

    pose, robust = PoseRobustGraspingExpert().config, RobustGraspingExpert().config
    assert isinstance(get_expert("grasping", "pose_robust"), PoseRobustGraspingExpert)
    assert (pose.robust_yaw_deg, pose.robust_shift) == (5.0, 0.002)
    assert replace(pose, robust_yaw_deg=0.0, robust_shift=0.0) == robust
    assert (robust.robust_yaw_deg, robust.robust_shift) == (0.0, 0.0)  # the robust lever's data is unchanged


def test_a_replay_held_longer_stays_within_the_episode_and_takes_any_draw():
    """``held_longer`` caps a long demonstration at MAX_STEPS, so every draw of ``perturbations``
    (MAX_STEPS rows) fits it; ``perturbed`` leaves the steps before ``start`` as they were."""
    from swim_demos.experts.search import MAX_STEPS, SearchConfig, held_longer, perturbations, perturbed

    seq = np.linspace(0.0, 0.1, 2 * (MAX_STEPS - 5)).reshape(-1, 2).astype(np.float32)
    longer = held_longer(seq, 10)
    assert longer.shape == (MAX_STEPS, 2) and longer.dtype == np.float64
    np.testing.assert_array_equal(longer[-5:], np.repeat(seq[-1:], 5, axis=0))
    (gain, noise), = perturbations(SearchConfig(robust_trials=1), np.random.default_rng(0))
    out = perturbed(longer, gain, noise, (0.0, 0.05), start=3)
    np.testing.assert_array_equal(out[:3], longer[:3])
    np.testing.assert_allclose(out[3:], np.clip(gain * longer[3:] + noise[3:], 0.0, 0.05))
    assert out.max() <= 0.05
