"""Tiny policy configs shared by the policy tests (a plain module: `conftest` names collide across test folders)."""

from __future__ import annotations

from swim_vla.configuration_swim_vla import method_config

TINY = {
    "vision.image_size": 32, "vision.patch_size": 8, "vision.hidden_size": 32, "vision.num_layers": 1,
    "vision.num_heads": 2, "vision.intermediate_size": 64,
    "trunk.hidden_size": 64, "trunk.num_layers": 2, "trunk.num_heads": 2, "trunk.intermediate_size": 128,
    "head.hidden_size": 128, "head.num_blocks": 2, "text.mode": "trainable", "text.embed_dim": 32,
    "vsp.hidden_size": 64, "train.warmup_steps": 10, "train.log_every": 10, "train.batch_size": 8,
    "train.checkpoint_every": 1000,
}


def tiny_config(method: str = "swim_vla", **overrides):
    kw = dict(TINY)
    kw.update(overrides)
    return method_config(method, **kw)


def fit_one_batch(model, b, steps: int, lr: float, metric: str) -> list[float]:
    """AdamW on one fixed batch for ``steps`` steps (grounding targets included); ``metric`` per step."""
    import torch

    opt = torch.optim.AdamW(model.parameters(), lr=lr)
    out_metric = []
    for _ in range(steps):
        out = model(b["images"], b["instructions"], b["tendons"], b["actions"], b["action_mask"], b["anchors"],
                    b["target_uv"], b.get("target_mark"))
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        out_metric.append(float(out[metric]))
    return out_metric
