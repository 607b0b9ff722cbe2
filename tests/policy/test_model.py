"""Model-level tests: overfitting per method, VSP, checkpoints, policy API, config validation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from swim_vla.checkpoint import FORMAT, CheckpointError, save_checkpoint
from swim_vla.configuration_swim_vla import ConfigError, SwimVLAConfig
from swim_vla.modeling_swim_vla import SwimVLAModel
from swim_vla.normalization import normalizers_from_stats
from swim_vla.policy import Policy, PolicyInputError
from swim_vla.synthetic import SyntheticDemoDataset
from swim_vla.train import _batch_to, collate

from policy_helpers import tiny_config

METHODS = ["swim_vla", "swim_vla_no_vsp", "swim_vla_no_diffusion", "openvla_oft"]


def _fit(cfg, ds, steps, lr=2e-3):
    torch.manual_seed(0)
    model = SwimVLAModel(cfg)
    norms = normalizers_from_stats(ds.stats)
    b = _batch_to(collate([ds[i] for i in range(len(ds))]), torch.device("cpu"), norms)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=lr)
    hist = []
    for _ in range(steps):
        out = model(b["images"], b["instructions"], b["tendons"], b["actions"], b["action_mask"], b["anchors"])
        opt.zero_grad()
        out["loss"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        hist.append({k: float(v.detach()) for k, v in out.items()})
    return model, norms, b, hist


def _chunk_errors(model, b, seed=0):
    """Masked mean |error| (normalised units) of the predicted chunks, and of the batch-mean chunk."""
    a, _, _ = model.predict_normalized(b["images"], b["instructions"], b["tendons"], torch.Generator().manual_seed(seed))
    m = b["action_mask"][..., None].float()
    err = float(((a - b["actions"]).abs() * m).sum() / (m.sum() * 2))
    mean = (b["actions"] * m).sum(0) / m.sum(0).clamp(min=1)
    base = float(((mean - b["actions"]).abs() * m).sum() / (m.sum() * 2))
    return err, base


@pytest.mark.parametrize("method", METHODS)
def test_each_method_overfits_tiny_batch(method):
    """Every method must reproduce each training sample's chunk from its own condition. For the
    diffusion head that means DDIM samples, not just a falling noise loss: an unconditional
    model also lowers the eps loss while sampling other samples' chunks (see docs/policy.md)."""
    cfg = tiny_config(method)
    assert cfg.method == {"swim_vla": "SWIM-VLA", "swim_vla_no_vsp": "SWIM-VLA w/o VSP",
                          "swim_vla_no_diffusion": "SWIM-VLA w/o diffusion", "openvla_oft": "OpenVLA-OFT"}[method]
    ds = SyntheticDemoDataset(4, seed=3)
    model, norms, b, hist = _fit(cfg, ds, 400)
    first = np.mean([h["action_loss"] for h in hist[:5]])
    last = np.mean([h["action_loss"] for h in hist[-10:]])
    assert last < 0.1 * first, (first, last)
    model.eval()
    base = None
    for seed in (0, 1):  # two independent DDIM draws (identical for the L1 heads)
        err, base = _chunk_errors(model, b, seed)
        assert err < 0.1 and err < 0.4 * base, f"seed {seed}: chunk error {err:.3f}, batch-mean baseline {base:.3f}"
    assert base > 0.2  # the batch really has distinct chunks to tell apart
    assert ("vsp_loss" in hist[0]) == cfg.use_vsp


@pytest.mark.slow
def test_diffusion_samples_reproduce_overfit_batch_longer_wider():
    cfg = tiny_config("swim_vla_no_vsp", **{"head.hidden_size": 256})
    ds = SyntheticDemoDataset(4, seed=3)
    model, _, b, _ = _fit(cfg, ds, 1500, lr=1e-3)
    model.eval()
    err, base = _chunk_errors(model, b)
    assert err < 0.05 and err < 0.2 * base, f"DDIM-sampled chunk error {err:.3f} (batch-mean {base:.3f})"


@pytest.mark.slow
def test_uniform_eps_loss_single_draw_collapses_conditioning():
    """The diagnosed failure, kept as a regression guard on the diagnosis: with the old training
    (uniform eps loss, one noise draw per item) the condition collapses and samples are no better
    than the batch mean. If this starts passing the other way, docs/policy.md needs revisiting."""
    cfg = tiny_config("swim_vla_no_vsp", **{"head.hidden_size": 256, "diffusion.noise_samples": 1,
                                             "diffusion.loss_weighting": "uniform"})
    ds = SyntheticDemoDataset(4, seed=3)
    model, _, b, _ = _fit(cfg, ds, 600, lr=1e-3)
    model.eval()
    err, base = _chunk_errors(model, b)
    # every item starts from the same seeded noise, so a model that ignores its condition returns
    # (nearly) the same chunk for all four items: their spread is far below the targets' spread
    a, _, _ = model.predict_normalized(b["images"], b["instructions"], b["tendons"], torch.Generator().manual_seed(0))
    spread = float((a - a.mean(0, keepdim=True)).abs().mean())
    assert err > 0.1 and spread < 0.5 * base, (err, base, spread)


def test_vsp_head_learns_anchors():
    cfg = tiny_config("swim_vla", **{"vsp.weight": 1.0})
    ds = SyntheticDemoDataset(8, seed=4)
    _, _, _, hist = _fit(cfg, ds, 120)
    assert hist[0]["vsp_px"] > 20  # untrained: tens of pixels
    assert np.mean([h["vsp_px"] for h in hist[-5:]]) < 5.0, hist[-1]


def test_masked_steps_do_not_contribute():
    cfg = tiny_config("openvla_oft")
    ds = SyntheticDemoDataset(4, seed=5, pad_fraction=1.0)
    torch.manual_seed(0)
    model = SwimVLAModel(cfg).eval()
    b = _batch_to(collate([ds[i] for i in range(4)]), torch.device("cpu"), normalizers_from_stats(ds.stats))
    loss = model(**{k: b[k] for k in ("tendons", "actions", "action_mask", "anchors")}, images=b["images"],
                 instructions=b["instructions"])["action_loss"]
    garbage = b["actions"].clone()
    garbage[~b["action_mask"]] = 50.0
    loss2 = model(b["images"], b["instructions"], b["tendons"], garbage, b["action_mask"], b["anchors"])["action_loss"]
    assert torch.allclose(loss, loss2)


def _saved_policy(tmp_path, method="swim_vla", kind="deployable", **ov):
    cfg = tiny_config(method, **ov)
    ds = SyntheticDemoDataset(4, seed=6)
    torch.manual_seed(0)
    model = SwimVLAModel(cfg).eval()
    norms = normalizers_from_stats(ds.stats)
    d = save_checkpoint(model, tmp_path / kind, norms, ds.fingerprint, kind)
    return model, norms, ds, d


def test_checkpoint_round_trip_identical_outputs(tmp_path):
    model, norms, ds, d = _saved_policy(tmp_path, kind="diagnostics")
    live = Policy(model, norms, {})
    loaded = Policy.load(d)
    assert loaded.meta["dataset_fingerprint"] == ds.fingerprint and loaded.meta["kind"] == "diagnostics"
    it = ds[0]
    o1 = live.predict(it["image"], it["instruction"], it["tendons"], seed=3)
    o2 = loaded.predict(it["image"], it["instruction"], it["tendons"], seed=3)
    np.testing.assert_array_equal(o1.commands, o2.commands)
    np.testing.assert_array_equal(o1.anchors, o2.anchors)
    assert o1.commands.shape == (15, 2) and o1.anchors.shape == (4, 2)
    # deployable drops the VSP head
    _, _, _, dd = _saved_policy(tmp_path, kind="deployable")
    dep = Policy.load(dd)
    assert not dep.has_anchors and dep.predict(it["image"], it["instruction"], it["tendons"]).anchors is None
    assert not any(k.startswith("vsp.") for k in dep.meta["shapes"])


@pytest.mark.parametrize("method", ["openvla_oft", "swim_vla"])
def test_predict_batched_matches_unbatched_and_physical_units(tmp_path, method):
    model, norms, ds, d = _saved_policy(tmp_path, method=method)
    p = Policy.load(d)
    items = [ds[i] for i in range(3)]
    imgs = np.stack([it["image"] for it in items])
    out = p.predict(imgs, [it["instruction"] for it in items], np.stack([it["tendons"] for it in items]))
    assert out.commands.shape == (3, 15, 2) and out.commands.dtype == np.float32
    single = p.predict(items[1]["image"], items[1]["instruction"], items[1]["tendons"])
    np.testing.assert_allclose(out.commands[1], single.commands, atol=1e-5)
    lo = np.array(ds.stats["commands"]["q01"]) - 1e-6
    hi = np.array(ds.stats["commands"]["q99"]) + 1e-6
    assert (out.commands >= lo).all() and (out.commands <= hi).all()


def test_bad_inputs_give_clear_errors(tmp_path):
    _, _, ds, d = _saved_policy(tmp_path, method="openvla_oft")
    p = Policy.load(d)
    it = ds[0]
    with pytest.raises(PolicyInputError, match="dtype must be uint8"):
        p.predict(it["image"].astype(np.float32), it["instruction"], it["tendons"])
    with pytest.raises(PolicyInputError, match="image shape"):
        p.predict(it["image"][:128], it["instruction"], it["tendons"])
    with pytest.raises(PolicyInputError, match="empty"):
        p.predict(it["image"], "   ", it["tendons"])
    with pytest.raises(PolicyInputError, match="max_tokens"):
        p.predict(it["image"], "reach " * 100, it["tendons"])
    with pytest.raises(PolicyInputError, match="NaN"):
        p.predict(it["image"], it["instruction"], np.array([np.nan, 0.2]))
    with pytest.raises(PolicyInputError, match="tendon_lengths shape"):
        p.predict(it["image"], it["instruction"], np.zeros(3))
    # extreme but finite tendons: never NaN, clipped to the command bounds
    out = p.predict(it["image"], it["instruction"], np.array([1e6, -1e6]))
    assert np.isfinite(out.commands).all()


def test_checkpoint_validation(tmp_path):
    import json

    _, _, _, d = _saved_policy(tmp_path)
    with pytest.raises(CheckpointError, match="kind"):
        Policy.load(d, kinds=("training",))
    meta = json.loads((d / "meta.json").read_text())
    meta["format_version"] = 99
    (d / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="format_version"):
        Policy.load(d)
    meta["format_version"], meta["format"] = 1, "something-else"
    (d / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="format"):
        Policy.load(d)
    with pytest.raises(CheckpointError, match="no such checkpoint directory"):
        Policy.load(tmp_path / "nope")
    # an unknown normalisation kind in the stats: named, never silently read as q01/q99
    meta["format"] = FORMAT
    meta["stats"]["commands"]["kind"] = "minmax"
    (d / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=r"meta\.json: bad normalisation stats: .*kind: unknown normalisation 'minmax'"):
        Policy.load(d)
    # shape mismatch between config and weights
    _, _, _, d2 = _saved_policy(tmp_path / "b")
    cfg = json.loads((d2 / "config.json").read_text())
    cfg["head"]["hidden_size"] = 64
    (d2 / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="shape"):
        Policy.load(d2)
    # a config of another method swapped in
    _, _, _, d3 = _saved_policy(tmp_path / "c")
    cfg = json.loads((d3 / "config.json").read_text())
    cfg["head"]["kind"] = "l1"
    (d3 / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="method 'SWIM-VLA'.*'SWIM-VLA w/o diffusion'"):
        Policy.load(d3)


def test_config_yaml_round_trip_and_errors(tmp_path):
    cfg = tiny_config("swim_vla_no_diffusion")
    cfg.save_yaml(tmp_path / "c.yaml")
    assert SwimVLAConfig.from_yaml(tmp_path / "c.yaml").to_dict() == cfg.to_dict()
    with pytest.raises(ConfigError, match="unknown key head.knd"):
        SwimVLAConfig.from_dict({"head": {"knd": "l1"}})
    with pytest.raises(ConfigError, match="head.kind"):
        SwimVLAConfig.from_dict({"head": {"kind": "transformer"}})
    with pytest.raises(ConfigError, match="vsp.weight"):
        SwimVLAConfig.from_dict({"vsp": {"weight": -1}})
    with pytest.raises(ConfigError, match="vision.image_size"):
        SwimVLAConfig.from_dict({"vision": {"image_size": 100, "patch_size": 16}})
    with pytest.raises(ConfigError, match="train.lr"):
        SwimVLAConfig.from_dict({"train": {"lr": "fast"}})


def test_shipped_configs_are_the_four_methods():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "configs" / "policy"
    got = {p.stem: SwimVLAConfig.from_yaml(p).method for p in sorted(root.glob("*.yaml"))}
    assert got == {"swim_vla": "SWIM-VLA", "swim_vla_no_vsp": "SWIM-VLA w/o VSP",
                   "swim_vla_no_diffusion": "SWIM-VLA w/o diffusion", "openvla_oft": "OpenVLA-OFT"}


def test_every_lever_config_loads_and_names_itself():
    """The lever configs are what docs/policy.md's runs were trained with: each must still load."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "configs" / "policy" / "levers"
    paths = sorted(root.glob("*.yaml"))
    assert len(paths) >= 5
    for p in paths:
        assert SwimVLAConfig.from_yaml(p).name == p.stem, p


@pytest.mark.parametrize("kind", ["siglip", "dinov2"])
def test_other_vision_towers_build_and_run(kind):
    cfg = tiny_config("swim_vla", **{"vision.kind": kind})
    m = SwimVLAModel(cfg).eval()
    a, anc, _ = m.predict_normalized(torch.zeros(2, 256, 256, 3, dtype=torch.uint8), ["reach the red block"] * 2,
                                  torch.zeros(2, 2), torch.Generator().manual_seed(0), with_anchors=True)
    assert a.shape == (2, 15, 2) and anc.shape == (2, 4, 2) and torch.isfinite(a).all()


def test_frozen_minilm_text_is_cached_and_frozen():
    cfg = tiny_config("openvla_oft", **{"text.mode": "minilm_frozen"})
    m = SwimVLAModel(cfg)
    assert not any("encoder" in k for k in m.state_dict())  # MiniLM weights not in the checkpoint
    f1 = m.text.features("reach the red block")
    assert f1.shape[-1] == 384 and m.text.features("reach the red block") is f1
    far = m.text.features("approach that blue item")
    near = m.text.features("touch the red block")
    cos = lambda a, b: torch.nn.functional.cosine_similarity(a.mean(0), b.mean(0), dim=0)
    assert cos(f1, near) > cos(f1, far)  # real pretrained embeddings, not random


def test_fp16_export_halves_the_file_and_predicts_like_the_original(tmp_path):
    from swim_vla.checkpoint import export_checkpoint

    model, norms, ds, d = _saved_policy(tmp_path, kind="diagnostics")
    out = export_checkpoint(d, tmp_path / "fp16", note={"command": "swim-flow train ..."})
    assert (out / "model.safetensors").stat().st_size < 0.6 * (d / "model.safetensors").stat().st_size
    a, b = Policy.load(d), Policy.load(out)
    assert b.meta["extra"]["export"]["storage_dtype"] == "float16"
    it = ds[1]
    oa = a.predict(it["image"], it["instruction"], it["tendons"], seed=2)
    ob = b.predict(it["image"], it["instruction"], it["tendons"], seed=2)
    scale = float(np.abs(oa.commands).max()) + 1e-6
    assert np.abs(oa.commands - ob.commands).max() < 0.02 * scale
    assert np.abs(oa.anchors - ob.anchors).max() < 0.01
    with pytest.raises(CheckpointError, match="export dtype"):
        export_checkpoint(d, tmp_path / "x", dtype="int8")
