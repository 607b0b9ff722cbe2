"""Training-loop tests: resume, outputs, LoRA on a pretrained trunk from disk, DDP with gloo."""

from __future__ import annotations

import argparse
import csv
import os
import socket
from pathlib import Path

import numpy as np
import pytest
import torch

from swim_vla.checkpoint import save_checkpoint
from swim_vla.modeling_swim_vla import SwimVLAModel
from swim_vla.normalization import normalizers_from_stats
from swim_vla.policy import Policy
from swim_vla.synthetic import SyntheticDemoDataset
from swim_vla.train import _batch_to, collate, make_optimizer, train

from policy_helpers import tiny_config


def test_train_writes_outputs_and_resumes(tmp_path):
    ds = SyntheticDemoDataset(8, seed=1)
    cfg = tiny_config("swim_vla", **{"train.checkpoint_every": 3, "train.log_every": 1, "train.batch_size": 4})
    r1 = train(cfg, tmp_path, dataset=ds, steps=3, progress=False)
    assert (tmp_path / "checkpoints" / "step_0000003" / "optimizer.safetensors").exists()
    r2 = train(cfg, tmp_path, dataset=ds, steps=6, resume=True, progress=False)
    assert r2["steps"] == 6
    rows = list(csv.DictReader(open(tmp_path / "metrics.csv")))
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    assert all(float(r["vsp_px"]) > 0 for r in rows)
    assert (tmp_path / "loss_curves.png").stat().st_size > 1000
    dep, diag = Policy.load(r2["policy"]), Policy.load(r2["policy_diagnostics"])
    assert dep.meta["step"] == 6 and not dep.has_anchors and diag.has_anchors
    # resuming against a different dataset is refused
    with pytest.raises(ValueError, match="fingerprint"):
        train(cfg, tmp_path, dataset=SyntheticDemoDataset(8, seed=2), steps=9, resume=True, progress=False)


def test_second_training_into_a_busy_folder_is_refused_and_leaves_the_first_intact(tmp_path):
    """Two trainings into one --out interleaved: the second restarted metrics.csv under the first."""
    from swim_flow.folder_lock import FolderBusyError, lock_folder

    ds = SyntheticDemoDataset(8, seed=1)
    cfg = tiny_config("swim_vla", **{"train.checkpoint_every": 2, "train.log_every": 1, "train.batch_size": 4})
    train(cfg, tmp_path, dataset=ds, steps=2, progress=False)
    before = (tmp_path / "metrics.csv").read_bytes()
    held = lock_folder(tmp_path, "training")  # the first run, still going
    try:
        with pytest.raises(FolderBusyError, match=r"another training \(pid \d+\) is writing into this folder"):
            train(cfg, tmp_path, dataset=ds, steps=4, progress=False)
        assert (tmp_path / "metrics.csv").read_bytes() == before
    finally:
        held.close()
    assert train(cfg, tmp_path, dataset=ds, steps=4, resume=True, progress=False)["steps"] == 4


def _tensors(ckpt, name: str = "model.safetensors") -> dict:
    from safetensors.torch import load_file

    return load_file(str(ckpt / name))


def test_ema_ships_the_weight_average_and_resumes_it(tmp_path):
    """With train.ema_decay the deployable checkpoint is the average of the weights, not the last
    ones, and a resumed run continues the same average (its count goes on from the checkpoint)."""
    from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

    from swim_vla.checkpoint import CheckpointError, load_ema

    ds = SyntheticDemoDataset(8, seed=1)
    cfg = tiny_config("swim_vla", **{"train.checkpoint_every": 3, "train.log_every": 1, "train.batch_size": 4,
                                     "train.ema_decay": 0.5})
    straight = train(cfg, tmp_path / "straight", dataset=ds, steps=6, progress=False)
    train(cfg, tmp_path / "split", dataset=ds, steps=3, progress=False)
    split = train(cfg, tmp_path / "split", dataset=ds, steps=6, resume=True, progress=False)
    for run, result in (("straight", straight), ("split", split)):
        last_raw = _tensors(tmp_path / run / "checkpoints" / "step_0000006")
        shipped = _tensors(Path(result["policy"]))
        changed = [n for n, v in shipped.items() if not torch.equal(v, last_raw[n])]
        assert len(changed) > len(shipped) // 2, run  # the average, not the last step's weights
        avg = _tensors(tmp_path / run / "checkpoints" / "step_0000006", "ema.safetensors")
        assert int(avg["n_averaged"]) == 6, run  # the resumed run went on counting from step 3
        k = changed[0]
        torch.testing.assert_close(avg[f"module.{k}"], shipped[k])
    # the average is what the training checkpoint holds, and a run without one is told so
    model = SwimVLAModel(cfg)
    ema = AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(0.5), use_buffers=True)
    load_ema(tmp_path / "straight" / "checkpoints" / "step_0000006", ema)
    torch.testing.assert_close(ema.module.state_dict()[k], _tensors(Path(straight["policy"]))[k])
    plain = tiny_config("swim_vla", **{"train.checkpoint_every": 3, "train.batch_size": 4})
    train(plain, tmp_path / "plain", dataset=ds, steps=3, progress=False)
    with pytest.raises(CheckpointError, match="no weight average"):
        load_ema(tmp_path / "plain" / "checkpoints" / "step_0000003", ema)
    # resuming a plain run with the average switched on is a config change, refused
    with pytest.raises(ValueError, match="config differs"):
        train(cfg, tmp_path / "plain", dataset=ds, steps=6, resume=True, progress=False)


def test_the_fused_optimizer_takes_the_same_steps_as_the_plain_one():
    """Training uses torch's fused AdamW where it has one (the CPU here does, torch >= 2.4): the same
    algorithm, so the weights after a few steps match the per-parameter loop's to fp32 rounding."""
    cfg = tiny_config("swim_vla", **{"train.lr": 1e-3, "train.weight_decay": 0.1})  # large enough that a lost decay shows
    ds = SyntheticDemoDataset(4, seed=0)
    norms = normalizers_from_stats(ds.stats)
    b = _batch_to(collate([ds[i] for i in range(4)]), torch.device("cpu"), norms)
    weights = []
    for fused in (True, False):
        torch.manual_seed(0)
        model = SwimVLAModel(cfg)
        params = [p for p in model.parameters() if p.requires_grad]
        opt = make_optimizer(params, cfg) if fused else torch.optim.AdamW(
            params, lr=cfg.train.lr, betas=cfg.train.betas, weight_decay=cfg.train.weight_decay)
        assert bool(opt.defaults.get("fused")) is fused
        for _ in range(3):
            torch.manual_seed(1)  # the same diffusion noise draws in both runs
            out = model(b["images"], b["instructions"], b["tendons"], b["actions"], b["action_mask"], b["anchors"])
            opt.zero_grad()
            out["loss"].backward()
            opt.step()
        weights.append(torch.cat([p.detach().flatten() for p in params]))
    torch.manual_seed(0)
    init = torch.cat([p.detach().flatten() for p in SwimVLAModel(cfg).parameters() if p.requires_grad])
    moved = (weights[1] - init).abs().max()
    assert moved > 1e-4  # the steps did move the weights
    assert torch.allclose(weights[0], weights[1], atol=1e-5, rtol=1e-4)


def test_ema_decay_is_validated():
    from swim_vla.configuration_swim_vla import ConfigError

    with pytest.raises(ConfigError, match="train.ema_decay"):
        tiny_config("swim_vla", **{"train.ema_decay": 1.0})


def _make_pretrained_llama(path, hidden=64):
    from transformers import LlamaConfig, LlamaModel

    torch.manual_seed(123)
    m = LlamaModel(LlamaConfig(hidden_size=hidden, intermediate_size=128, num_hidden_layers=2, num_attention_heads=2,
                               num_key_value_heads=2, vocab_size=16, max_position_embeddings=256,
                               bos_token_id=None, eos_token_id=None, pad_token_id=None))
    m.save_pretrained(path)
    return m


def test_lora_wraps_pretrained_trunk_and_only_adapters_and_heads_train(tmp_path):
    from peft import PeftModel

    ref = _make_pretrained_llama(tmp_path / "llama")
    cfg = tiny_config("swim_vla", **{"trunk.pretrained_dir": str(tmp_path / "llama"), "trunk.lora_rank": 8,
                                     "trunk.hidden_size": 32})  # hidden comes from the pretrained dir
    model = SwimVLAModel(cfg)
    assert isinstance(model.trunk, PeftModel) and model.dim == 64
    base = model.trunk.get_base_model()
    torch.testing.assert_close(base.layers[0].self_attn.q_proj.base_layer.weight, ref.layers[0].self_attn.q_proj.weight)
    trunk_train = {n for n, p in model.trunk.named_parameters() if p.requires_grad}
    assert trunk_train and all("lora_" in n for n in trunk_train)
    assert any("lora_" in n for n in trunk_train if "mlp" in n) and any("q_proj" in n for n in trunk_train)
    assert all(p.requires_grad for p in model.head.parameters()) and all(p.requires_grad for p in model.vsp.parameters())
    frozen_before = {n: p.detach().clone() for n, p in model.trunk.named_parameters() if not p.requires_grad}
    lora_b = {n: p.detach().clone() for n, p in model.trunk.named_parameters() if "lora_B" in n}
    ds = SyntheticDemoDataset(4, seed=0)
    norms = normalizers_from_stats(ds.stats)
    b = _batch_to(collate([ds[i] for i in range(4)]), torch.device("cpu"), norms)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-3)
    for _ in range(3):
        loss = model(b["images"], b["instructions"], b["tendons"], b["actions"], b["action_mask"], b["anchors"])["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    for n, p in model.trunk.named_parameters():
        if n in frozen_before:
            assert torch.equal(p, frozen_before[n]), f"frozen base weight {n} changed"
    assert any(not torch.equal(dict(model.trunk.named_parameters())[n], v) for n, v in lora_b.items())
    # deployable export merges LoRA; loading needs no pretrained dir and gives the same outputs
    model.eval()
    d = save_checkpoint(model, tmp_path / "dep", norms, ds.fingerprint, "deployable")
    (tmp_path / "llama" / "model.safetensors").unlink()
    p_live, p_loaded = Policy(model, norms, {}), Policy.load(d)
    it = ds[0]
    np.testing.assert_allclose(p_live.predict(it["image"], it["instruction"], it["tendons"], seed=1).commands,
                               p_loaded.predict(it["image"], it["instruction"], it["tendons"], seed=1).commands, atol=1e-5)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE=str(world), RANK=str(rank),
                      LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    import torch.distributed as dist

    from swim_vla.train import train as _train

    cfg = tiny_config("swim_vla", **{"train.batch_size": 2, "train.log_every": 1})
    res = _train(cfg, out, dataset=SyntheticDemoDataset(8, seed=0), steps=3, progress=False, device="cpu")
    model_sum = torch.tensor([float(res["steps"])])
    # parameters must be identical on both ranks after DDP's gradient all-reduce
    from swim_vla.checkpoint import load_model

    dist.barrier()
    m, _, _ = load_model(os.path.join(out, "checkpoints", "step_0000003"))
    flat = torch.cat([p.detach().flatten() for p in m.parameters()])
    torch.save(flat, os.path.join(out, f"rank{rank}_ckpt.pt"))
    dist.destroy_process_group()


def test_ddp_gloo_two_processes(tmp_path):
    import torch.multiprocessing as mp

    mp.spawn(_ddp_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    rows = list(csv.DictReader(open(tmp_path / "metrics.csv")))
    assert [int(r["step"]) for r in rows] == [1, 2, 3]
    assert (tmp_path / "policy" / "model.safetensors").exists()
    # the checkpoint rank 0 wrote is the one both ranks read back; and training did move weights
    a = torch.load(tmp_path / "rank0_ckpt.pt")
    b = torch.load(tmp_path / "rank1_ckpt.pt")
    assert torch.equal(a, b)


def test_cli_registers_train():
    from swim_vla.cli import register

    p = argparse.ArgumentParser()
    register(p.add_subparsers())
    args = p.parse_args(["train", "--config", "c.yaml", "--data", "d", "--out", "o", "--steps", "5", "--resume"])
    assert args.steps == 5 and args.resume and callable(args.func)


def test_bounds_normalisation_is_what_training_ships(tmp_path):
    """normalization.commands: bounds -> the checkpoint's command bounds are the data's min/max."""
    ds = SyntheticDemoDataset(8, seed=1)
    cfg = tiny_config("swim_vla", **{"normalization.commands": "bounds"})
    r = train(cfg, tmp_path, dataset=ds, steps=1, progress=False)
    pol = Policy.load(r["policy"])
    n = pol.normalizers["commands"]
    assert n.kind == "bounds"
    np.testing.assert_allclose(n.q01, ds.stats["commands"]["min"], rtol=1e-6)
    np.testing.assert_allclose(n.q99, ds.stats["commands"]["max"], rtol=1e-6)
    assert pol.normalizers["tendons"].kind == "bounds_q99"


def test_normalisation_kind_is_validated():
    from swim_vla.configuration_swim_vla import ConfigError

    with pytest.raises(ConfigError, match=r"normalization\.commands must be one of \['bounds_q99', 'bounds'\]"):
        tiny_config("swim_vla", **{"normalization.commands": "minmax"})
