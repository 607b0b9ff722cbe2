"""Scheduler maths and normalisation (no model)."""

import math

import numpy as np
import pytest
import torch

from swim_vla.diffusion import DDIMScheduler, cosine_betas
from swim_vla.normalization import Normalizer, normalizers_from_stats


def test_timesteps_leading_spacing():
    s = DDIMScheduler(50, 10)
    assert s.timesteps.tolist() == [45, 40, 35, 30, 25, 20, 15, 10, 5, 0]


def test_cosine_schedule_closed_form():
    T = 50
    b = cosine_betas(T)
    assert b.dtype == torch.float32 and b.shape == (T,)
    ab = torch.cumprod(1 - b, 0)
    f = lambda t: math.cos((t / T + 0.008) / 1.008 * math.pi / 2) ** 2
    for n in (0, 10, 25, 48):  # before the 0.999 cap, abar_n = f(n+1)/f(0)
        assert ab[n].item() == pytest.approx(f(n + 1) / f(0), rel=1e-4)
    assert (b <= 0.999).all() and (b[1:] >= b[:-1]).all()


def test_add_noise_closed_form():
    s = DDIMScheduler()
    g = torch.Generator().manual_seed(0)
    x0, eps = torch.randn(4, 15, 2, generator=g), torch.randn(4, 15, 2, generator=g)
    t = torch.tensor([0, 7, 30, 49])
    xn = s.add_noise(x0, eps, t)
    for i, ti in enumerate(t.tolist()):
        ab = s.alphas_cumprod[ti]
        torch.testing.assert_close(xn[i], ab.sqrt() * x0[i] + (1 - ab).sqrt() * eps[i])
    # statistics: for large batches the noised sample has variance abar*var(x0) + (1-abar)
    x0 = torch.full((20000, 1), 0.5)
    xn = s.add_noise(x0, torch.randn(20000, 1, generator=g), torch.full((20000,), 25))
    ab = s.alphas_cumprod[25].item()
    assert xn.mean().item() == pytest.approx(0.5 * math.sqrt(ab), abs=0.02)
    assert xn.var().item() == pytest.approx(1 - ab, rel=0.05)


def test_perfect_noise_oracle_recovers_x0():
    s = DDIMScheduler(50, 10)
    g = torch.Generator().manual_seed(1)
    x0 = torch.rand(3, 15, 2, generator=g) * 2 - 1

    def oracle(x, n):
        ab = s.alphas_cumprod[n].view(-1, 1, 1)
        return (x - ab.sqrt() * x0) / (1 - ab).sqrt()

    out = s.sample(oracle, x0.shape, torch.Generator().manual_seed(2))
    torch.testing.assert_close(out, x0, atol=1e-5, rtol=0)
    # a wrong oracle (predicting zero noise) does not recover it: the test can fail
    bad = s.sample(lambda x, n: torch.zeros_like(x), x0.shape, torch.Generator().manual_seed(2))
    assert (bad - x0).abs().max() > 0.1


def test_sampling_is_seeded():
    s = DDIMScheduler()
    f = lambda x, n: 0.1 * x
    a = s.sample(f, (2, 15, 2), torch.Generator().manual_seed(5))
    b = s.sample(f, (2, 15, 2), torch.Generator().manual_seed(5))
    c = s.sample(f, (2, 15, 2), torch.Generator().manual_seed(6))
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_normalisation_round_trip_and_bounds():
    rng = np.random.default_rng(0)
    x = rng.uniform([0.0, 0.1], [0.3, 0.4], size=(500, 2)).astype(np.float32)
    stats = {"commands": {"q01": np.quantile(x, 0.01, 0), "q99": np.quantile(x, 0.99, 0), "min": x.min(0), "max": x.max(0)},
             "tendons": {"q01": [0.2, 0.2], "q99": [0.3, 0.3]}}
    n = normalizers_from_stats(stats)["commands"]
    y = n.normalize(x)
    assert y.min() >= -1 and y.max() <= 1
    inside = ((x >= n.q01) & (x <= n.q99)).all(1)
    torch.testing.assert_close(n.unnormalize(y)[inside], torch.from_numpy(x)[inside], atol=1e-5, rtol=0)
    # formula check on one value
    v = float(2 * (x[0, 0] - n.q01[0]) / (n.q99[0] - n.q01[0] + 1e-8) - 1)
    assert y[0, 0].item() == pytest.approx(max(-1.0, min(1.0, v)), abs=1e-6)


def test_constant_dimension_maps_to_zero():
    n = Normalizer("commands", [0.1, 0.0], [0.1, 1.0], [0.1, 0.0], [0.1, 1.0])
    y = n.normalize(torch.tensor([[0.1, 0.5]]))
    assert y[0, 0].item() == 0.0 and y[0, 1].item() == pytest.approx(0.0, abs=1e-6)
    assert n.unnormalize(y)[0, 0].item() == pytest.approx(0.1, abs=1e-6)


def test_bad_stats_rejected():
    with pytest.raises(KeyError, match="q99"):
        normalizers_from_stats({"commands": {"q01": [0, 0]}, "tendons": {"q01": [0, 0], "q99": [1, 1]}})
    with pytest.raises(ValueError, match="q99 < q01"):
        Normalizer("tendons", [1.0, 0.0], [0.0, 1.0])


def _commands_with_a_saturated_tail():
    """Torques like the grasp demonstrations: most below 0.12, fewer than 1 % at the drive limit 0.15."""
    rng = np.random.default_rng(1)
    x = rng.uniform(0.0, 0.12, size=(1000, 2)).astype(np.float32)
    x[:5] = 0.15  # 0.5 % at the limit: above the 99th percentile
    return {"commands": {"q01": np.quantile(x, 0.01, 0), "q99": np.quantile(x, 0.99, 0), "min": x.min(0),
                         "max": x.max(0)},
            "tendons": {"q01": [0.2, 0.2], "q99": [0.3, 0.3], "min": [0.2, 0.2], "max": [0.3, 0.3]}}


def test_bounds_kind_lets_the_policy_reach_the_drive_limit():
    stats = _commands_with_a_saturated_tail()
    q99 = normalizers_from_stats(stats)["commands"]
    full = normalizers_from_stats(stats, {"commands": "bounds"})["commands"]
    top = torch.ones(1, 2)  # the largest value a clipped diffusion sample can take
    assert q99.unnormalize(top).max().item() < 0.1499  # bounds_q99: the limit is out of reach
    torch.testing.assert_close(full.unnormalize(top), torch.full((1, 2), 0.15), atol=1e-6, rtol=0)
    # under bounds the limit and a torque just below it stay apart; under bounds_q99 both clip to 1
    pair = torch.tensor([[0.15, 0.14]])
    assert full.normalize(pair)[0, 0] > full.normalize(pair)[0, 1]
    assert q99.normalize(pair)[0, 0] == q99.normalize(pair)[0, 1] == 1.0
    assert normalizers_from_stats(stats, {"commands": "bounds"})["tendons"].kind == "bounds_q99"


def test_normalisation_kind_survives_the_checkpoint_dict():
    stats = _commands_with_a_saturated_tail()
    n = normalizers_from_stats(stats, {"commands": "bounds"})["commands"]
    back = Normalizer.from_dict("commands", n.to_dict())
    assert back.kind == "bounds" and np.allclose(back.q99, 0.15)
    legacy = {k: v for k, v in n.to_dict().items() if k != "kind"}  # checkpoints written before kinds
    assert Normalizer.from_dict("commands", legacy).kind == "bounds_q99"
    with pytest.raises(ValueError, match=r"stats\['commands'\]\.kind.*'minmax'"):
        Normalizer.from_dict("commands", {**n.to_dict(), "kind": "minmax"})
    with pytest.raises(ValueError, match="unknown kind 'minmax'"):
        normalizers_from_stats(stats, {"commands": "minmax"})
    with pytest.raises(KeyError, match="lacks 'max'"):
        normalizers_from_stats({"commands": {"q01": [0, 0], "q99": [1, 1], "min": [0, 0]},
                                "tendons": stats["tendons"]}, {"commands": "bounds"})
