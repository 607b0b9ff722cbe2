"""Training loop (Diffusion-Policy style, kept flat on purpose so it reads top to bottom).

AdamW (fused where torch has a kernel) + linear warmup + cosine decay, an optional EMA of the weights, optional bf16 autocast,
gradient clipping, periodic training checkpoints with resume, tqdm progress, metrics CSV and a
loss-curve PNG. Distributed when launched by ``torchrun`` (NCCL on GPUs, gloo on CPU); LoRA on the
trunk whenever the config names ``trunk.pretrained_dir``.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import shutil
import time
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler, WeightedRandomSampler

from swim_flow.errors import UserError
from swim_flow.folder_lock import lock_folder

from .augment import random_shift
from .checkpoint import load_ema, load_model, load_optimizer, read_checkpoint, save_checkpoint
from .configuration_swim_vla import ConfigError, SwimVLAConfig
from .modeling_swim_vla import SwimVLAModel
from .normalization import delta_normalizer, normalizers_from_stats, proprio_input

CKPT_DIR = "checkpoints"
METRICS = "metrics.csv"
FIELDS = ["step", "lr", "loss", "action_loss", "vsp_loss", "vsp_px", "ground_px", "mark_px", "scene_px",
          "samples_per_s", "elapsed_s"]
LOGGED = ("loss", "action_loss", "vsp_loss", "vsp_px", "ground_px", "mark_px", "scene_px")
KEEP_CHECKPOINTS = 2


class ResumeError(UserError, ValueError):
    """``--resume`` onto a run whose config or dataset differs."""


def collate(items: list[dict]) -> dict[str, Any]:
    """Stack contract items; images stay uint8 (the model preprocesses them)."""
    out = {
        "image": torch.from_numpy(np.stack([it["image"] for it in items])),
        "instruction": [it["instruction"] for it in items],
        "tendons": torch.from_numpy(np.stack([it["tendons"] for it in items]).astype(np.float32)),
        "anchors": torch.from_numpy(np.stack([it["anchors"] for it in items]).astype(np.float32)),
        "actions": torch.from_numpy(np.stack([it["actions"] for it in items]).astype(np.float32)),
        "action_mask": torch.from_numpy(np.stack([it["action_mask"] for it in items]).astype(bool)),
    }
    if all("prev_tendons" in it for it in items):  # the lengths one step earlier (tendon_velocity)
        out["prev_tendons"] = torch.from_numpy(np.stack([it["prev_tendons"] for it in items]).astype(np.float32))
    if all("prev_command" in it for it in items):  # the command sent before the frame (previous_command)
        out["prev_command"] = torch.from_numpy(np.stack([it["prev_command"] for it in items]).astype(np.float32))
    if all("step" in it for it in items):  # commands executed before the sample (episode_clock)
        out["step"] = torch.tensor([int(it["step"]) for it in items], dtype=torch.long)
    if all("task" in it for it in items):
        out["task"] = [it["task"] for it in items]
    for key in ("target_uv", "target_mark"):
        if all(key in it for it in items):
            out[key] = torch.from_numpy(np.stack([it[key] for it in items]).astype(np.float32))
    return out


def lr_lambda(cfg: SwimVLAConfig, total: int):
    tr = cfg.train

    def f(step: int) -> float:
        if step < tr.warmup_steps:
            return (step + 1) / tr.warmup_steps
        p = min(1.0, (step - tr.warmup_steps) / max(1, total - tr.warmup_steps))
        return tr.min_lr_ratio + (1 - tr.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * p))

    return f


def make_optimizer(params: list[torch.nn.Parameter], cfg: SwimVLAConfig) -> torch.optim.AdamW:
    """AdamW with the config's settings, fused into one kernel where torch has one for the device
    (CPU and CUDA from torch 2.4): one update over the model's ~200 parameter tensors instead of a
    loop of small ops, 5-7 % faster training steps at one CPU thread here (none measurable at two).
    The same algorithm (fp32 rounding aside) with the same state dict, so checkpoints resume either way."""
    kw = dict(lr=cfg.train.lr, betas=cfg.train.betas, weight_decay=cfg.train.weight_decay)
    try:
        return torch.optim.AdamW(params, fused=True, **kw)
    except (RuntimeError, ValueError, TypeError):  # no fused kernel for this device / torch version
        return torch.optim.AdamW(params, **kw)


def use_bf16(cfg: SwimVLAConfig, device: torch.device) -> bool:
    """auto: bf16 on CUDA with bf16 support; fp32 on CPU, where bf16 autocast measured slower
    for this model size (benchmarks/policy.py prints both)."""
    p = cfg.train.precision
    if p == "auto":
        return device.type == "cuda" and torch.cuda.is_bf16_supported()
    return p == "bf16"


def _dist_setup() -> tuple[int, int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if torch.cuda.is_available() else "gloo")
    if dist.is_initialized():
        return dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", dist.get_rank()))
    return 0, 1, 0


def latest_checkpoint(out_dir: Path) -> Optional[Path]:
    d = out_dir / CKPT_DIR
    if not d.is_dir():
        return None
    cands = sorted(p for p in d.iterdir() if p.is_dir() and p.name.startswith("step_") and (p / "meta.json").exists())
    return cands[-1] if cands else None


def held_mask(batch: dict, hold_tasks: tuple[str, ...]) -> torch.Tensor:
    """The batch's action mask with the padding past an episode's end unmasked for ``hold_tasks``:
    the padding repeats the last command, which is what the robot holds once a sequence ends, so
    for those tasks it is a target (``train.hold_tasks``), not a gap."""
    mask = batch["action_mask"]
    if not hold_tasks:
        return mask
    if "task" not in batch:
        raise ConfigError("train.hold_tasks: the dataset's samples carry no task")
    held = torch.tensor([t in hold_tasks for t in batch["task"]], dtype=torch.bool)
    return mask | held[:, None]


def _batch_to(batch: dict, device: torch.device, norms, shift_px: int = 0,
              generator: Optional[torch.Generator] = None, clock: bool = False, last_command: bool = False,
              hold_tasks: tuple[str, ...] = ()) -> dict:
    if "tendon_deltas" in norms and "prev_tendons" not in batch:
        raise ConfigError("tendon_velocity: the dataset's samples carry no prev_tendons")
    if clock and "step" not in batch:
        raise ConfigError("episode_clock: the dataset's samples carry no step")
    if last_command and "prev_command" not in batch:
        raise ConfigError("previous_command: the dataset's samples carry no prev_command")
    images, (anchors, target, mark) = random_shift(batch["image"], shift_px, generator,
                                                   (batch["anchors"], batch.get("target_uv"), batch.get("target_mark")))
    return {
        "images": images.to(device, non_blocking=True),
        "instructions": batch["instruction"],
        "tendons": proprio_input(norms, batch["tendons"], batch.get("prev_tendons"),
                                 "tendon_deltas" in norms, batch["step"] if clock else None,
                                 batch["prev_command"] if last_command else None).to(device),
        "actions": norms["commands"].normalize(batch["actions"]).to(device),
        "action_mask": held_mask(batch, hold_tasks).to(device),
        "anchors": anchors.to(device),
        "target_uv": None if target is None else target.to(device),
        "target_mark": None if mark is None else mark.to(device),
    }


def sample_weights(dataset: Any, cfg: SwimVLAConfig) -> torch.Tensor | None:
    """Sampling weight per sample, or None for uniform draws: ``train.start_weight`` for the first
    ``train.start_steps`` steps of each episode of the ``train.start_tasks`` (1 elsewhere), then
    scaled so that each task gets its ``train.task_shares`` share of the draws."""
    tr = cfg.train
    if tr.start_weight == 1.0 and not tr.task_shares:
        return None
    if not hasattr(dataset, "sample_steps") or not hasattr(dataset, "sample_tasks"):
        raise ConfigError(f"train.start_weight and train.task_shares need a dataset that knows each sample's "
                          f"step and task (swim_demos.DemoDataset), not {type(dataset).__name__}")
    tasks = np.asarray(dataset.sample_tasks())
    early = (np.asarray(dataset.sample_steps()) < tr.start_steps) & np.isin(tasks, list(tr.start_tasks))
    weights = np.where(early, tr.start_weight, 1.0)
    if tr.task_shares:
        present = sorted(set(tasks.tolist()))
        missing = [t for t in present if t not in tr.task_shares]
        if missing:
            raise ConfigError(f"train.task_shares has no share for {missing[0]!r}, a task of the data "
                              f"(tasks in the data: {present})")
        absent = [t for t in tr.task_shares if t not in present]
        if absent:
            raise ConfigError(f"train.task_shares.{absent[0]}: the data has no {absent[0]} samples "
                              f"(tasks in the data: {present})")
        total = sum(tr.task_shares.values())
        for task, share in tr.task_shares.items():
            mask = tasks == task
            weights[mask] *= share / total / weights[mask].sum()
    return torch.from_numpy(weights).double()


class SceneBatches:
    """Random batches of grounding scenes (``train.grounding_scenes``) for the locator alone:
    uint8 images shifted as the demonstrations are, their instructions and target positions."""

    def __init__(self, cfg: SwimVLAConfig):
        from swim_demos.grounding_scenes import GroundingScenes

        gs = cfg.train.grounding_scenes
        try:
            self.scenes = GroundingScenes(gs.path)
        except UserError as exc:
            raise ConfigError(f"train.grounding_scenes.path: {exc}") from None
        if len(self.scenes) == 0:
            raise ConfigError(f"train.grounding_scenes.path: {gs.path} holds no scenes")
        self.batch_size, self.shift_px = gs.batch_size, cfg.train.augment.shift_px
        self.gen = torch.Generator()  # seeded with the step training starts (or resumes) from

    @property
    def fingerprint(self) -> str:
        return self.scenes.fingerprint

    def next(self) -> tuple[torch.Tensor, list[str], torch.Tensor]:
        idx = torch.randint(len(self.scenes), (self.batch_size,), generator=self.gen)
        items = [self.scenes[int(i)] for i in idx]
        images = torch.from_numpy(np.stack([it["image"] for it in items]))
        uv = torch.from_numpy(np.stack([it["target_uv"] for it in items]))
        images, (uv,) = random_shift(images, self.shift_px, self.gen, (uv,))
        return images, [it["instruction"] for it in items], uv


def scene_loss(model: SwimVLAModel, scenes: SceneBatches, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """(mean distance of keypoint 0 from the named target, normalised; the same in pixels) on one
    batch of grounding scenes."""
    images, instructions, uv = scenes.next()
    where = model.locate_only(images.to(device), instructions).float()
    loss = (where - uv.to(device)).norm(dim=-1).mean()
    return loss, (loss * model.cfg.image_shape[1]).detach()


def train(cfg: SwimVLAConfig, out_dir: str | Path, dataset: Any = None, data_dir: Optional[str | Path] = None,
          steps: Optional[int] = None, resume: bool = False, device: Optional[str] = None,
          progress: bool = True) -> dict[str, Any]:
    """Train ``cfg`` on ``dataset`` (or ``swim_demos.dataset.DemoDataset(data_dir)``); returns the
    last logged metrics and output paths. ``steps`` overrides ``cfg.train.steps``.

    The main process holds ``out_dir``'s lock for the whole run: a second training into the same
    folder is refused (FolderBusyError) instead of restarting its metrics and checkpoints."""
    if dataset is None:  # opened (and so checked) first: a refused dataset leaves no output folder
        if data_dir is None:
            raise ValueError("train() needs dataset= or data_dir=")
        from swim_demos.dataset import DemoDataset

        dataset = DemoDataset(data_dir)
    rank, world, local_rank = _dist_setup()
    lock = lock_folder(out_dir, "training") if rank == 0 else None
    try:
        return _train(cfg, Path(out_dir), dataset, steps, resume, device, progress, rank, world, local_rank)
    finally:
        if lock is not None:
            lock.close()


def _train(cfg: SwimVLAConfig, out_dir: Path, dataset: Any, steps: Optional[int],
           resume: bool, device: Optional[str], progress: bool, rank: int, world: int, local_rank: int
           ) -> dict[str, Any]:
    total = int(steps or cfg.train.steps)
    if device is None:
        device = f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu"
    dev = torch.device(device)
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    if cfg.train.augment.mirror:
        if not hasattr(dataset, "episodes"):
            raise ConfigError("train.augment.mirror needs a demonstration dataset with scene specs "
                              f"(swim_demos.DemoDataset), not {type(dataset).__name__}")
        from swim_demos.mirror import MirroredDemos

        dataset = MirroredDemos(dataset)
    norms = normalizers_from_stats(dataset.stats, dataclasses.asdict(cfg.normalization))
    if cfg.tendon_velocity:
        if not hasattr(dataset, "tendon_series"):
            raise ConfigError("tendon_velocity needs a dataset of episodes (its tendon_series), not "
                              f"{type(dataset).__name__}")
        norms["tendon_deltas"] = delta_normalizer(dataset.tendon_series())
    fingerprint = str(getattr(dataset, "fingerprint", "unknown"))
    scenes = None
    if cfg.train.grounding_scenes.path is not None:
        if world > 1:
            raise ConfigError("train.grounding_scenes is not supported with several training processes (torchrun)")
        scenes = SceneBatches(cfg)
        fingerprint += f"+scenes:{scenes.fingerprint}"  # resume and the checkpoint know both

    torch.manual_seed(cfg.train.seed)  # identical init on every rank (DDP also broadcasts rank 0)
    model = SwimVLAModel(cfg).to(dev)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = make_optimizer(params, cfg)
    ema = None
    if cfg.train.ema_decay > 0:  # the average the deployable checkpoint is made of
        from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

        ema = AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(cfg.train.ema_decay), use_buffers=True)
    start = 0
    ckpt = latest_checkpoint(out_dir) if resume else None
    if ckpt is not None:
        c_cfg, meta, _ = read_checkpoint(ckpt, ("training",))
        if c_cfg.to_dict() != cfg.to_dict():
            raise ResumeError(f"--resume: config differs from the one in {ckpt}")
        if meta["dataset_fingerprint"] != fingerprint:
            raise ResumeError(f"--resume: dataset fingerprint {fingerprint} != {meta['dataset_fingerprint']} in {ckpt}")
        loaded, _, _ = load_model(ckpt, ("training",))
        model.load_state_dict(loaded.state_dict())
        load_optimizer(ckpt, opt)
        if ema is not None:
            load_ema(ckpt, ema)
        start = int(meta["step"])
    torch.manual_seed(cfg.train.seed * 1000 + rank + start)  # per-rank noise/dropout stream
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda(cfg, total), last_epoch=start - 1) if start else \
        torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda(cfg, total))
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[dev.index] if dev.type == "cuda" else None)

    bs = cfg.train.batch_size
    weights = sample_weights(dataset, cfg)
    if world > 1 and weights is not None:
        raise ConfigError("train.start_weight and train.task_shares are not supported with several training "
                          "processes (torchrun)")
    if world > 1:
        sampler = DistributedSampler(dataset, num_replicas=world, rank=rank, shuffle=True, seed=cfg.train.seed,
                                     drop_last=len(dataset) >= bs * world)
    elif weights is not None:
        sampler = WeightedRandomSampler(weights, num_samples=len(dataset), replacement=True,
                                        generator=torch.Generator().manual_seed(cfg.train.seed + start))
    else:
        sampler = RandomSampler(dataset, generator=torch.Generator().manual_seed(cfg.train.seed + start))
    loader = DataLoader(dataset, batch_size=bs, sampler=sampler, collate_fn=collate, num_workers=cfg.train.num_workers,
                        drop_last=len(dataset) >= bs, persistent_workers=cfg.train.num_workers > 0)
    bf16 = use_bf16(cfg, dev)
    aug_gen = torch.Generator().manual_seed(cfg.train.seed * 7919 + rank + start)
    if scenes is not None:
        scenes.gen.manual_seed(cfg.train.seed * 104729 + rank + start)

    is_main = rank == 0
    if is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        new_csv = not (out_dir / METRICS).exists() or start == 0
        csv_f = open(out_dir / METRICS, "w" if new_csv else "a", newline="")
        writer = csv.DictWriter(csv_f, fieldnames=FIELDS)
        if new_csv:
            writer.writeheader()
    pbar = None
    if is_main and progress:
        from tqdm.auto import tqdm

        pbar = tqdm(total=total, initial=start, desc=f"train {cfg.method}", dynamic_ncols=True)

    last: dict[str, Any] = {}
    acc: dict[str, list[float]] = {}
    t0 = time.perf_counter()
    t_log, n_log = t0, 0
    step, epoch = start, 0
    net.train()
    while step < total:
        if isinstance(sampler, DistributedSampler):
            sampler.set_epoch(epoch)
        for batch in loader:
            if step >= total:
                break
            b = _batch_to(batch, dev, norms, cfg.train.augment.shift_px, aug_gen, cfg.episode_clock,
                          cfg.previous_command, tuple(cfg.train.hold_tasks))
            with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=bf16):
                out = net(b["images"], b["instructions"], b["tendons"], b["actions"], b["action_mask"], b["anchors"],
                          b["target_uv"], b["target_mark"])
                if scenes is not None:
                    s_loss, out["scene_px"] = scene_loss(model, scenes, dev)
                    out["loss"] = out["loss"] + cfg.grounding.weight * s_loss
            opt.zero_grad(set_to_none=True)
            out["loss"].backward()
            torch.nn.utils.clip_grad_norm_(params, cfg.train.grad_clip)
            opt.step()
            sched.step()
            if ema is not None:
                ema.update_parameters(model)
            step += 1
            n_log += b["images"].shape[0] * world
            for k in LOGGED:
                if k in out:
                    acc.setdefault(k, []).append(float(out[k].detach()))
            if pbar is not None:
                pbar.update(1)
            if step % cfg.train.log_every == 0 or step == total:
                now = time.perf_counter()
                row = {k: float(np.mean(v)) for k, v in acc.items()}
                row.update(step=step, lr=sched.get_last_lr()[0], samples_per_s=n_log / max(now - t_log, 1e-9),
                           elapsed_s=now - t0)
                acc, t_log, n_log = {}, now, 0
                last = row
                if is_main:
                    writer.writerow({k: row.get(k, "") for k in FIELDS})
                    csv_f.flush()
                    if pbar is not None:
                        pbar.set_postfix(loss=f"{row['loss']:.4f}", **({"vsp_px": f"{row['vsp_px']:.1f}"} if "vsp_px" in row else {}))
            if step % cfg.train.checkpoint_every == 0 or step == total:
                if is_main:
                    save_checkpoint(model, out_dir / CKPT_DIR / f"step_{step:07d}", norms, fingerprint, "training", step, opt,
                                    ema=ema)
                    _prune(out_dir / CKPT_DIR)
                if world > 1:
                    dist.barrier()
        epoch += 1

    result: dict[str, Any] = {"metrics": last, "out_dir": str(out_dir), "steps": step}
    if is_main:
        if pbar is not None:
            pbar.close()
        csv_f.close()
        final = model if ema is None else ema.module  # the weight average, when the config asks for one
        result["policy"] = str(save_checkpoint(final, out_dir / "policy", norms, fingerprint, "deployable", step))
        if model.vsp is not None or model.grounding is not None:
            result["policy_diagnostics"] = str(save_checkpoint(final, out_dir / "policy_diagnostics", norms, fingerprint,
                                                               "diagnostics", step))
        result["plot"] = str(plot_curves(out_dir / METRICS, out_dir / "loss_curves.png", cfg.method))
    if world > 1:
        dist.barrier()
    return result


def _prune(d: Path) -> None:
    cands = sorted(p for p in d.iterdir() if p.is_dir() and p.name.startswith("step_"))
    for p in cands[:-KEEP_CHECKPOINTS]:
        shutil.rmtree(p, ignore_errors=True)


def plot_curves(metrics_csv: Path, out_png: Path, title: str = "") -> Path:
    """Action loss (log scale) and VSP error in pixels against step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(open(metrics_csv)))
    steps = [int(r["step"]) for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    ax[0].plot(steps, [float(r["action_loss"]) for r in rows])
    ax[0].set_yscale("log")
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("action loss")
    vsp = [(s, float(r["vsp_px"])) for s, r in zip(steps, rows) if r.get("vsp_px")]
    if vsp:
        ax[1].plot(*zip(*vsp), color="tab:orange")
    ax[1].set_xlabel("step")
    ax[1].set_ylabel("VSP error [px]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    return out_png
