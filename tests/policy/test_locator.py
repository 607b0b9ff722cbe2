"""The target locator: FiLM conv net + spatial softmax that finds the named object (docs/policy.md)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from swim_vla.checkpoint import save_checkpoint
from swim_vla.configuration_swim_vla import ConfigError
from swim_vla.locator import TargetLocator, keypoint_features
from swim_vla.modeling_swim_vla import SwimVLAModel
from swim_vla.normalization import normalizers_from_stats
from swim_vla.policy import Policy
from swim_vla.synthetic import SyntheticDemoDataset
from swim_vla.train import _batch_to, collate

from policy_helpers import fit_one_batch, tiny_config

LOCATOR = {"locator.enabled": True, "locator.image_size": 32, "locator.channels": 8, "locator.keypoints": 2,
           "locator.fourier_bands": 4}


class _Peak(nn.Module):
    """Stands in for the 1x1 read-out: one keypoint map peaked at (row, col)."""

    def __init__(self, side: int, row: int, col: int) -> None:
        super().__init__()
        self.side, self.row, self.col = side, row, col

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        m = torch.full((x.shape[0], 1, self.side, self.side), -50.0)
        m[:, :, self.row, self.col] = 50.0
        return m


def test_spatial_softmax_reads_u_as_the_column_and_v_as_the_row():
    loc = TargetLocator(text_dim=4, image_size=64, channels=8, keypoints=1)
    loc.to_maps = _Peak(16, row=2, col=11)
    kp = loc(torch.zeros(3, 3, 64, 64), torch.zeros(3, 4))
    torch.testing.assert_close(kp, torch.tensor([[(11 + 0.5) / 16, (2 + 0.5) / 16]]).expand(3, 1, 2))
    f = keypoint_features(kp, bands=3)
    assert f.shape == (3, 1, 2 + 12) and torch.isfinite(f).all()


def _blobs(n: int, g: torch.Generator, cols: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Images with a red and a blue 6-px square; the text vector names one; the label is its centre."""
    img = torch.full((n, 3, 48, 48), -1.0)
    text = torch.zeros(n, 2)
    uv = torch.zeros(n, 2)
    for i in range(n):
        pos = []
        while len(pos) < 2:
            r, c = (int(torch.randint(3, 39, (1,), generator=g)), int(torch.randint(cols[0], cols[1], (1,), generator=g)))
            if all(abs(r - a) > 8 or abs(c - b) > 8 for a, b in pos):
                pos.append((r, c))
        for k, (r, c) in enumerate(pos):
            img[i, 0 if k == 0 else 2, r : r + 6, c : c + 6] = 1.0
        which = int(torch.randint(0, 2, (1,), generator=g))
        text[i, which] = 1.0
        r, c = pos[which]
        uv[i] = torch.tensor([(c + 3) / 48, (r + 3) / 48])
    return img, text, uv


def test_locator_finds_the_named_object_in_places_it_was_never_trained_on():
    """Translation equivariance, the reason for a conv locator: train with both objects in the
    left half of the image, test with them in the right half."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    loc = TargetLocator(text_dim=2, image_size=48, channels=8, keypoints=1)
    opt = torch.optim.Adam(loc.parameters(), lr=3e-3)
    for _ in range(300):
        img, text, uv = _blobs(16, g, cols=(3, 18))
        loss = (loc(img, text)[:, 0] - uv).norm(dim=-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    img, text, uv = _blobs(64, g, cols=(24, 39))
    with torch.no_grad():
        err_px = ((loc(img, text)[:, 0] - uv).norm(dim=-1) * 48).mean()
        swapped = ((loc(img, 1 - text)[:, 0] - uv).norm(dim=-1) * 48).mean()
    assert err_px < 4.0, float(err_px)  # found, where it never saw an object
    assert swapped > 8.0, float(swapped)  # and it is the instruction that says which one


def test_locator_is_supervised_by_the_grounding_loss_and_ships_with_the_policy(tmp_path):
    cfg = tiny_config("swim_vla", **LOCATOR, **{"grounding.weight": 1.0})
    assert not cfg.use_grounding  # the MLP grounding head is replaced, not added
    ds = SyntheticDemoDataset(8, seed=4)
    torch.manual_seed(0)
    model = SwimVLAModel(cfg)
    assert model.grounding is None and model.param_counts()["locator"] > 0
    norms = normalizers_from_stats(ds.stats)
    b = _batch_to(collate([ds[i] for i in range(8)]), torch.device("cpu"), norms)
    px = fit_one_batch(model, b, 60, 2e-3, "ground_px")
    assert np.mean(px[-5:]) < 0.5 * px[0], (px[0], px[-5:])
    assert model.locator.to_maps.weight.grad is not None and float(model.locator_to_head.weight.grad.abs().sum()) > 0
    model.eval()
    dep = Policy.load(save_checkpoint(model, tmp_path / "dep", norms, ds.fingerprint, "deployable"))
    assert any(k.startswith("locator.") for k in dep.meta["shapes"])  # on the action path: deployed
    it = ds[0]
    with torch.no_grad():
        want, _, _ = model.predict_normalized(b["images"][:1], b["instructions"][:1], b["tendons"][:1],
                                              torch.Generator().manual_seed(0))
    out = dep.predict(it["image"], it["instruction"], it["tendons"], seed=0)
    np.testing.assert_allclose(out.commands, dep.normalizers["commands"].unnormalize(want).numpy()[0], atol=1e-5)
    # every query also says where it located the target: the same estimate as Policy.locate
    assert out.target.shape == (2,)
    np.testing.assert_allclose(out.target, dep.locate(it["image"], it["instruction"], it["tendons"]), atol=1e-6)
    assert dep.predict(it["image"], it["instruction"], it["tendons"], return_anchors=False).target is None


def test_locator_keys_are_validated():
    with pytest.raises(ConfigError, match="locator.image_size"):
        tiny_config("swim_vla", **{**LOCATOR, "locator.image_size": 30})
    with pytest.raises(ConfigError, match="locator.keypoints"):
        tiny_config("swim_vla", **{**LOCATOR, "locator.keypoints": 0})
    d = tiny_config("swim_vla").to_dict()
    d["locator"]["enbled"] = True
    from swim_vla.configuration_swim_vla import SwimVLAConfig

    with pytest.raises(ConfigError, match="unknown key locator.enbled"):
        SwimVLAConfig.from_dict(d)


def test_the_target_mark_supervises_keypoint_1_and_cylinders_take_no_part():
    """``grounding.mark_weight``: keypoint 1 learns the target's corner (here: the other blob, a
    point the locator can see), keypoint 0 still the centre; NaN marks add no loss."""
    cfg = tiny_config("swim_vla", **LOCATOR, **{"grounding.weight": 1.0, "grounding.mark_weight": 1.0})
    ds = SyntheticDemoDataset(8, seed=4)
    torch.manual_seed(0)
    model = SwimVLAModel(cfg)
    b = _batch_to(collate([ds[i] for i in range(8)]), torch.device("cpu"), normalizers_from_stats(ds.stats))
    b["target_mark"] = torch.from_numpy(np.stack([ds.pos[i, 1 - ds.target[i]] for i in range(8)]).astype(np.float32))
    px = fit_one_batch(model, b, 80, 2e-3, "mark_px")
    assert np.mean(px[-5:]) < 0.5 * px[0], (px[0], px[-5:])
    out = model(b["images"], b["instructions"], b["tendons"], b["actions"], b["action_mask"], b["anchors"],
                b["target_uv"], b["target_mark"])
    assert float(out["ground_px"]) < 8.0 and float(out["mark_px"]) < 0.25 * px[0]  # two keypoints, two points
    nan = torch.full_like(b["target_mark"], float("nan"))
    out = model(b["images"], b["instructions"], b["tendons"], b["actions"], b["action_mask"], b["anchors"],
                b["target_uv"], nan)
    assert "mark_loss" not in out and torch.isfinite(out["loss"])
    off = SwimVLAModel(tiny_config("swim_vla", **LOCATOR, **{"grounding.weight": 1.0}))
    out = off(b["images"], b["instructions"], b["tendons"], b["actions"], b["action_mask"], b["anchors"],
              b["target_uv"], b["target_mark"])
    assert "mark_loss" not in out  # weight 0: the free keypoints stay free


def test_mark_weight_is_validated_by_name():
    with pytest.raises(ConfigError, match="grounding.mark_weight must be >= 0"):
        tiny_config("swim_vla", **LOCATOR, **{"grounding.mark_weight": -1.0})
    with pytest.raises(ConfigError, match="grounding.mark_weight: .*locator.enabled"):
        tiny_config("swim_vla", **{"grounding.mark_weight": 0.5})
    with pytest.raises(ConfigError, match="locator.keypoints >= 2"):
        tiny_config("swim_vla", **{**LOCATOR, "locator.keypoints": 1, "grounding.mark_weight": 0.5})
