"""Training levers of the task-success work: grounding head, random shifts, mirrored demos in training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from swim_vla.augment import random_shift
from swim_vla.checkpoint import save_checkpoint
from swim_vla.configuration_swim_vla import ConfigError, SwimVLAConfig
from swim_vla.modeling_swim_vla import SwimVLAModel
from swim_vla.normalization import normalizers_from_stats
from swim_vla.policy import Policy
from swim_vla.synthetic import SyntheticDemoDataset
from swim_vla.train import _batch_to, collate, train

from policy_helpers import fit_one_batch, tiny_config


def test_grounding_head_learns_the_named_target_and_packing_is_masked():
    cfg = tiny_config("openvla_oft", **{"grounding.weight": 1.0, "grounding.hidden_size": 64})
    ds = SyntheticDemoDataset(8, seed=4)
    torch.manual_seed(0)
    model = SwimVLAModel(cfg)
    b = _batch_to(collate([ds[i] for i in range(8)]), torch.device("cpu"), normalizers_from_stats(ds.stats))
    px = fit_one_batch(model, b, 150, 2e-3, "ground_px")
    assert px[0] > 20 and np.mean(px[-5:]) < 6.0, (px[0], px[-5:])
    # items with no named target (NaN) take no part: all-NaN gives no grounding loss at all
    nan = torch.full_like(b["target_uv"], float("nan"))
    out = model(b["images"], b["instructions"], b["tendons"], b["actions"], b["action_mask"], b["anchors"], nan)
    assert "ground_loss" not in out and torch.isfinite(out["loss"])
    half = b["target_uv"].clone()
    half[:4] = float("nan")
    g_half = model(b["images"], b["instructions"], b["tendons"], b["actions"], b["action_mask"], b["anchors"], half)
    assert torch.isfinite(g_half["ground_loss"])


def test_grounding_head_is_dropped_from_deployable_and_kept_in_diagnostics(tmp_path):
    cfg = tiny_config("swim_vla", **{"grounding.weight": 0.15, "grounding.hidden_size": 32})
    ds = SyntheticDemoDataset(4, seed=6)
    model = SwimVLAModel(cfg).eval()
    norms = normalizers_from_stats(ds.stats)
    dep = Policy.load(save_checkpoint(model, tmp_path / "dep", norms, ds.fingerprint, "deployable"))
    diag = Policy.load(save_checkpoint(model, tmp_path / "diag", norms, ds.fingerprint, "diagnostics"))
    assert not any(k.startswith("grounding.") for k in dep.meta["shapes"]) and not dep.meta["has_grounding"]
    assert any(k.startswith("grounding.") for k in diag.meta["shapes"]) and diag.meta["has_grounding"]
    it = ds[0]
    np.testing.assert_array_equal(dep.predict(it["image"], it["instruction"], it["tendons"]).commands,
                                  diag.predict(it["image"], it["instruction"], it["tendons"]).commands)
    # the diagnostics grounding head's estimate is a (u, v) like the locator's, the same as locate's
    out = diag.predict(it["image"], it["instruction"], it["tendons"])
    assert out.target.shape == (2,) and dep.predict(it["image"], it["instruction"], it["tendons"]).target is None
    np.testing.assert_allclose(out.target, diag.locate(it["image"], it["instruction"], it["tendons"]), atol=1e-6)


def test_old_configs_and_checkpoints_without_the_new_keys_still_load(tmp_path):
    d = tiny_config("swim_vla").to_dict()
    del d["grounding"], d["train"]["augment"]
    cfg = SwimVLAConfig.from_dict(d)
    assert cfg.grounding.weight == 0 and not cfg.train.augment.mirror and cfg.train.augment.shift_px == 0
    with pytest.raises(ConfigError, match="train.augment.shift_px"):
        SwimVLAConfig.from_dict({**d, "train": {**d["train"], "augment": {"shift_px": 99}}})
    with pytest.raises(ConfigError, match="train.augment.mirorr"):
        SwimVLAConfig.from_dict({**d, "train": {**d["train"], "augment": {"mirorr": True}}})
    with pytest.raises(ConfigError, match="grounding.weight"):
        SwimVLAConfig.from_dict({**d, "grounding": {"weight": -1.0}})


def test_random_shift_moves_labels_with_the_pixels():
    img = np.zeros((2, 64, 64, 3), np.uint8)
    img[:, 20, 30] = 255  # one bright pixel at (u, v) = (30.5, 20.5) px
    labels = torch.tensor([[[30.5 / 64, 20.5 / 64]], [[30.5 / 64, 20.5 / 64]]])
    target = torch.tensor([[30.5 / 64, 20.5 / 64], [float("nan"), float("nan")]])
    g = torch.Generator().manual_seed(3)
    out, (lab, tgt) = random_shift(torch.from_numpy(img), 6, g, (labels, target))
    for i in range(2):
        v, u = np.argwhere(out[i, :, :, 0].numpy() == 255)[0]
        assert lab[i, 0, 0] * 64 == pytest.approx(u + 0.5) and lab[i, 0, 1] * 64 == pytest.approx(v + 0.5)
    assert tgt[0, 0] * 64 == pytest.approx(lab[0, 0, 0] * 64) and torch.isnan(tgt[1]).all()
    assert not torch.equal(out, torch.from_numpy(img))  # (seed 3 draws non-zero shifts)
    same, _ = random_shift(torch.from_numpy(img), 0, g, ())
    assert torch.equal(same, torch.from_numpy(img))


def test_mirror_needs_a_dataset_with_scene_specs(tmp_path):
    cfg = tiny_config("openvla_oft", **{"train.augment.mirror": True})
    with pytest.raises(ConfigError, match="mirror needs a demonstration dataset"):
        train(cfg, tmp_path / "run", dataset=SyntheticDemoDataset(8), steps=1, progress=False)


def test_classifier_free_guidance_trains_a_null_condition_and_steers_samples():
    cfg = tiny_config("swim_vla_no_vsp", **{"diffusion.cond_dropout": 0.5, "diffusion.guidance_scale": 1.0})
    ds = SyntheticDemoDataset(8, seed=4)
    torch.manual_seed(0)
    model = SwimVLAModel(cfg)
    assert model.head.null_cond is not None and model.head.null_cond.requires_grad
    b = _batch_to(collate([ds[i] for i in range(8)]), torch.device("cpu"), normalizers_from_stats(ds.stats))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    for _ in range(3):  # the head's output layer starts at zero: nothing upstream has a gradient at step 0
        opt.zero_grad()
        out = model(b["images"], b["instructions"], b["tendons"], b["actions"], b["action_mask"], b["anchors"])
        out["loss"].backward()
        opt.step()
    assert float(model.head.null_cond.grad.abs().sum()) > 0  # the dropped items train the null condition
    with torch.no_grad():
        model.head.null_cond.normal_()
    g = lambda: torch.Generator().manual_seed(1)  # noqa: E731
    plain, _, _ = model.eval().predict_normalized(b["images"], b["instructions"], b["tendons"], g())
    model.cfg.diffusion.guidance_scale = 1.0
    again, _, _ = model.predict_normalized(b["images"], b["instructions"], b["tendons"], g())
    torch.testing.assert_close(plain, again)
    model.cfg.diffusion.guidance_scale = 3.0
    guided, _, _ = model.predict_normalized(b["images"], b["instructions"], b["tendons"], g())
    assert not torch.allclose(plain, guided) and torch.isfinite(guided).all()
    # the checkpoint format carries the null condition; configs refuse guidance without it
    with pytest.raises(ConfigError, match="needs diffusion.cond_dropout > 0"):
        tiny_config("swim_vla", **{"diffusion.guidance_scale": 2.0})
    with pytest.raises(ConfigError, match="cond_dropout"):
        tiny_config("swim_vla", **{"diffusion.cond_dropout": 1.0})
    assert SwimVLAModel(tiny_config("swim_vla")).head.null_cond is None  # old checkpoints: unchanged tensors


def test_hold_tasks_make_the_padding_past_an_episode_end_a_target_for_those_tasks_only():
    from swim_vla.train import held_mask

    ds = SyntheticDemoDataset(16, seed=3)
    b = collate([ds[i] for i in range(16)])
    assert not b["action_mask"].all()  # some chunks run past their episode's end
    assert held_mask(b, ("reaching",)).all()  # the synthetic samples are reaching ones
    assert torch.equal(held_mask(b, ("grasping",)), b["action_mask"]) and torch.equal(held_mask(b, ()), b["action_mask"])
    norms = normalizers_from_stats(ds.stats)
    assert _batch_to(b, torch.device("cpu"), norms, hold_tasks=("reaching",))["action_mask"].all()
    del b["task"]
    with pytest.raises(ConfigError, match="hold_tasks: the dataset's samples carry no task"):
        held_mask(b, ("reaching",))
    with pytest.raises(ConfigError, match=r"train.hold_tasks\[1\] must be one of"):
        tiny_config("swim_vla", **{"train.hold_tasks": ["grasping", "holding"]})


def test_training_with_hold_tasks_supervises_the_padding(monkeypatch, tmp_path):
    seen: list[torch.Tensor] = []
    forward = SwimVLAModel.forward

    def spy(self, images, instructions, tendons, actions, action_mask, *args, **kwargs):
        seen.append(action_mask.clone())
        return forward(self, images, instructions, tendons, actions, action_mask, *args, **kwargs)

    monkeypatch.setattr(SwimVLAModel, "forward", spy)
    ds = SyntheticDemoDataset(16, seed=3)
    train(tiny_config("swim_vla"), tmp_path / "masked", dataset=ds, steps=4, progress=False)
    assert not all(m.all() for m in seen)  # the same draws hold padding ...
    seen.clear()
    train(tiny_config("swim_vla", **{"train.hold_tasks": ["reaching"]}), tmp_path / "held", dataset=ds, steps=4,
          progress=False)
    assert len(seen) == 4 and all(m.all() for m in seen)  # ... which is supervised with hold_tasks
