"""Policy checkpoints: safetensors weights + JSON config/meta; loading never unpickles.

A checkpoint directory holds ``model.safetensors``, ``config.json`` (the SwimVLAConfig),
``meta.json`` (format name/version, kind, normalisation stats, dataset fingerprint, trunk
architecture, tensor shapes, library versions) and, for ``training`` checkpoints, the optimizer
state as ``optimizer.safetensors`` + ``optimizer.json``.

Kinds: ``deployable`` (VSP head dropped, LoRA merged), ``diagnostics`` (deployable + VSP head,
so anchor predictions can be logged at deployment), ``training`` (everything, for resume).
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Optional

import torch
from safetensors.torch import load_file, save_file

from swim_flow import safe_yaml
from swim_flow.errors import UserError

from .configuration_swim_vla import SwimVLAConfig
from .normalization import Normalizer

FORMAT = "swim-vla-policy"
FORMAT_VERSION = 1
KINDS = ("deployable", "diagnostics", "training")
WEIGHTS, CONFIG, META = "model.safetensors", "config.json", "meta.json"
OPTIM_T, OPTIM_J = "optimizer.safetensors", "optimizer.json"
EMA_T = "ema.safetensors"


class CheckpointError(UserError, RuntimeError):
    """The directory is not a valid SWIM-VLA checkpoint of the expected kind/version/shapes."""


def _versions() -> dict[str, str]:
    import peft
    import transformers

    return {"torch": torch.__version__, "transformers": transformers.__version__, "peft": peft.__version__}


def _export_state(model: torch.nn.Module, kind: str) -> tuple[dict[str, torch.Tensor], bool, bool, bool]:
    """State dict for a kind: (tensors, lora_wrapped, has_vsp, has_grounding). Deployable
    checkpoints drop the training-only heads (VSP, grounding); diagnostics keep them."""
    lora = bool(getattr(model, "lora", False))
    if kind != "training" and lora:
        model = copy.deepcopy(model)
        model.trunk = model.trunk.merge_and_unload()
        lora = False
    sd = model.state_dict()
    has_vsp = model.vsp is not None
    has_grounding = getattr(model, "grounding", None) is not None
    if kind == "deployable":
        sd = {k: v for k, v in sd.items() if not k.startswith(("vsp.", "grounding."))}
        has_vsp = has_grounding = False
    return {k: v.detach().to("cpu").contiguous().clone() for k, v in sd.items()}, lora, has_vsp, has_grounding


def save_checkpoint(model: torch.nn.Module, out_dir: str | Path, normalizers: dict[str, Normalizer],
                    fingerprint: str, kind: str = "deployable", step: int = 0,
                    optimizer: Optional[torch.optim.Optimizer] = None, extra: Optional[dict[str, Any]] = None,
                    ema: Optional[torch.nn.Module] = None) -> Path:
    """Write a checkpoint atomically (temp dir + rename). ``ema`` (a training checkpoint's weight
    average, ``torch.optim.swa_utils.AveragedModel``) is stored beside the optimizer state so that
    a resumed run continues the same average."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    model = getattr(model, "module", model)  # unwrap DDP
    out_dir = Path(out_dir)
    tensors, lora, has_vsp, has_grounding = _export_state(model, kind)
    cfg: SwimVLAConfig = model.cfg
    meta = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "kind": kind, "method": cfg.method, "step": int(step),
        "dataset_fingerprint": str(fingerprint), "stats": {k: n.to_dict() for k, n in normalizers.items()},
        "trunk_config": model.trunk_config, "lora": lora, "has_vsp": has_vsp,
        "has_grounding": has_grounding, "shapes": {k: list(v.shape) for k, v in tensors.items()}, "versions": _versions(), "extra": extra or {},
    }
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    save_file(tensors, str(tmp / WEIGHTS))
    (tmp / CONFIG).write_text(cfg.to_json())
    (tmp / META).write_text(json.dumps(meta, indent=2))
    if optimizer is not None:
        ot, oj = _flatten_optimizer(optimizer)
        ot["rng.torch"] = torch.get_rng_state()
        save_file(ot, str(tmp / OPTIM_T))
        (tmp / OPTIM_J).write_text(json.dumps(oj))
    if ema is not None:
        save_file({k: v.detach().cpu().contiguous().clone() for k, v in ema.state_dict().items()}, str(tmp / EMA_T))
    if out_dir.exists():
        old = out_dir.with_name(out_dir.name + ".old")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(out_dir, old)
        os.replace(tmp, out_dir)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out_dir)
    return out_dir


def read_checkpoint(ckpt_dir: str | Path, kinds: tuple[str, ...] = KINDS
                    ) -> tuple[SwimVLAConfig, dict[str, Any], dict[str, torch.Tensor]]:
    """Read and validate (config, meta, tensors); raises CheckpointError naming the problem."""
    d = Path(ckpt_dir)
    if not d.is_dir():
        raise CheckpointError(f"{d}: no such checkpoint directory")
    for f in (WEIGHTS, CONFIG, META):
        if not (d / f).is_file():
            raise CheckpointError(f"{d}: not a SWIM-VLA checkpoint (missing {f})")
    meta = _read_json(d / META)
    if not isinstance(meta, dict):
        raise CheckpointError(f"{d / META}: expected a JSON object")
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{d}: format is {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{d}: format_version {meta.get('format_version')!r}, this code reads {FORMAT_VERSION}")
    if meta.get("kind") not in kinds:
        raise CheckpointError(f"{d}: checkpoint kind {meta.get('kind')!r}, expected one of {kinds}")
    try:
        cfg = SwimVLAConfig.from_dict(_read_json(d / CONFIG))
    except (ValueError, TypeError) as e:  # ConfigError (a ValueError), or not a mapping
        raise CheckpointError(f"{d / CONFIG}: {e}") from None
    if "method" in meta and meta["method"] != cfg.method:  # e.g. a config.json edited or swapped in
        raise CheckpointError(f"{d}: meta.json says method {meta['method']!r}, its config.json describes {cfg.method!r}")
    try:
        tensors = load_file(str(d / WEIGHTS))
    except Exception as e:  # safetensors raises its own error type for a corrupt or truncated file
        raise CheckpointError(f"{d / WEIGHTS}: cannot read the weights ({type(e).__name__}: {e})") from None
    shapes = meta.get("shapes", {})
    if set(shapes) != set(tensors):
        missing = sorted(set(shapes) ^ set(tensors))[:3]
        raise CheckpointError(f"{d}: weights and meta.shapes disagree on keys, e.g. {missing}")
    for k, v in tensors.items():
        if list(v.shape) != shapes[k]:
            raise CheckpointError(f"{d}: tensor {k} has shape {list(v.shape)}, meta says {shapes[k]}")
        if v.is_floating_point() and not bool(torch.isfinite(v).all()):
            raise CheckpointError(f"{d}: tensor {k} contains NaN/Inf")
    return cfg, meta, tensors


def _read_json(path: Path) -> Any:
    """A checkpoint's JSON file (UTF-8, valid JSON) or CheckpointError naming it."""
    try:
        return safe_yaml.load_json(path)
    except safe_yaml.UserFileError as e:
        raise CheckpointError(str(e)) from None


def load_model(ckpt_dir: str | Path, kinds: tuple[str, ...] = KINDS):
    """Rebuild the SwimVLAModel from a checkpoint (no pretrained dir needed) and load weights."""
    from .modeling_swim_vla import SwimVLAModel

    cfg, meta, tensors = read_checkpoint(ckpt_dir, kinds)
    model = SwimVLAModel(cfg, trunk_config=meta["trunk_config"], lora=meta["lora"], with_vsp=meta["has_vsp"],
                         with_grounding=bool(meta.get("has_grounding", False)))
    expected = model.state_dict()
    for k, v in expected.items():
        if k not in tensors:
            raise CheckpointError(f"{ckpt_dir}: missing tensor {k} for config {cfg.name!r}")
        if tensors[k].shape != v.shape:
            raise CheckpointError(f"{ckpt_dir}: tensor {k} has shape {list(tensors[k].shape)}, model expects {list(v.shape)}")
    extra = sorted(set(tensors) - set(expected))
    if extra:
        raise CheckpointError(f"{ckpt_dir}: unexpected tensors for this config, e.g. {extra[:3]}")
    model.load_state_dict(tensors, strict=True)
    try:
        normalizers = {k: Normalizer.from_dict(k, v) for k, v in meta["stats"].items()}
    except (KeyError, TypeError, ValueError) as e:  # a hand-edited or foreign meta.json
        raise CheckpointError(f"{Path(ckpt_dir) / 'meta.json'}: bad normalisation stats: {e}") from None
    needed = ("commands", "tendons") + (("tendon_deltas",) if cfg.tendon_velocity else ())
    missing = [k for k in needed if k not in normalizers]
    if missing:
        raise CheckpointError(f"{ckpt_dir}: meta stats lack {missing} (this config needs {list(needed)})")
    return model, normalizers, meta


def _flatten_optimizer(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, Any] = {}
    for idx, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"state.{idx}.{k}"] = v.detach().cpu().contiguous()
            else:
                scalars[f"{idx}.{k}"] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def load_optimizer(ckpt_dir: str | Path, opt: torch.optim.Optimizer) -> None:
    """Restore optimizer state and the torch RNG from a training checkpoint."""
    d = Path(ckpt_dir)
    if not (d / OPTIM_T).is_file():
        raise CheckpointError(f"{d}: no optimizer state (not a training checkpoint)")
    tensors = load_file(str(d / OPTIM_T))
    oj = _read_json(d / OPTIM_J)
    state: dict[int, dict[str, Any]] = {}
    for key, v in tensors.items():
        if key.startswith("state."):
            _, idx, name = key.split(".", 2)
            state.setdefault(int(idx), {})[name] = v
    for key, v in oj["scalars"].items():
        idx, name = key.split(".", 1)
        state.setdefault(int(idx), {})[name] = v
    opt.load_state_dict({"state": state, "param_groups": oj["param_groups"]})
    if "rng.torch" in tensors:
        torch.set_rng_state(tensors["rng.torch"])


def load_ema(ckpt_dir: str | Path, ema: torch.nn.Module) -> None:
    """Restore a training checkpoint's weight average into ``ema`` (an ``AveragedModel``)."""
    d = Path(ckpt_dir)
    if not (d / EMA_T).is_file():
        raise CheckpointError(f"{d}: no weight average ({EMA_T}) in this training checkpoint; "
                              "it was trained without train.ema_decay")
    try:
        tensors = load_file(str(d / EMA_T))
        ema.load_state_dict(tensors, strict=True)
    except Exception as e:  # a corrupt file or one of another model
        raise CheckpointError(f"{d / EMA_T}: cannot restore the weight average ({type(e).__name__}: {e})") from None


def export_checkpoint(src: str | Path, out_dir: str | Path, dtype: str = "float16",
                      note: Optional[dict[str, Any]] = None) -> Path:
    """Copy a deployable/diagnostics checkpoint with its weights stored as ``dtype`` (e.g. to ship it).

    The model still runs in float32: ``load_model`` casts on load. ``meta.extra.export`` records
    the source, the storage dtype and ``note`` (e.g. the command that trained it).
    """
    if dtype not in ("float16", "bfloat16", "float32"):
        raise CheckpointError(f"export dtype must be float16, bfloat16 or float32, got {dtype!r}")
    cfg, meta, tensors = read_checkpoint(src, ("deployable", "diagnostics"))
    want = getattr(torch, dtype)
    tensors = {k: (v.to(want) if v.is_floating_point() else v).contiguous() for k, v in tensors.items()}
    meta = dict(meta)
    meta["extra"] = {**meta.get("extra", {}), "export": {"from": str(src), "storage_dtype": dtype, **(note or {})}}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(out / WEIGHTS))
    (out / CONFIG).write_text(cfg.to_json())
    (out / META).write_text(json.dumps(meta, indent=2))
    return out
