"""Does the target locator find the named object better when it also trains on grounding scenes?

The policy's held-out reaching misses are locator misses: it puts the target on a distractor of the
target's colour on the other side (docs/policy.md). This trains the locator alone (its conv net and
the instruction projection it reads; ViT, trunk and heads unused) from a policy config, on the
demonstrations' reaching and grasping frames (mirrored, shifted, as the policy's training sees
them), once without and once with grounding scenes (``swim-flow demos scenes``), for the same steps
and seed, and measures each on the held-out test conditions' first frames (training phrasings):
median error, share within 10 px, share on the target's side of the body, and the same on the test
layouts that hold a distractor of the target's colour. Run by hand:

    .venv/bin/python benchmarks/locator_scenes.py --data data/demos_canonical \\
        --scenes data/grounding_scenes [--steps 3000] [--out runs/locator_scenes]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch


def test_frames(tasks: tuple[str, ...]) -> list[dict]:
    """The held-out test conditions' first frames, their instructions and where their targets are."""
    from spirob.sampling import default_count, get_condition
    from swim_demos import sim

    env = sim.make_env(render=True)
    out = []
    for task in tasks:
        for i in range(default_count(task, "test")):
            spec = get_condition(task, "test", i)
            obs = sim.reset(env, spec)
            tgt = spec.target
            confuser = any(o is not tgt and o.colour == tgt.colour for o in spec.objects)
            out.append({"task": task, "image": obs.image, "instruction": spec.instruction, "confuser": confuser,
                        "uv": env.project(np.array([[tgt.x, tgt.y]]), z=tgt.height)[0]})
    env.close()
    return out


def train_locator(cfg, demos, scenes, steps: int, batch: int, seed: int) -> torch.nn.Module:
    from swim_vla.augment import random_shift
    from swim_vla.modeling_swim_vla import SwimVLAModel
    from swim_vla.train import SceneBatches, scene_loss

    torch.manual_seed(seed)
    model = SwimVLAModel(cfg)
    params = list(model.locator.parameters()) + list(model.text_proj.parameters())
    opt = torch.optim.AdamW(params, lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)
    rng = np.random.default_rng(seed)
    gen = torch.Generator().manual_seed(seed)
    labelled = np.arange(len(demos))  # reaching and grasping only: every sample names its target
    batches = None
    if scenes is not None:
        batches = SceneBatches(cfg)
        batches.gen.manual_seed(seed)
    for step in range(steps):
        items = [demos[int(i)] for i in rng.choice(labelled, batch)]
        images = torch.from_numpy(np.stack([it["image"] for it in items]))
        uv = torch.from_numpy(np.stack([it["target_uv"] for it in items]).astype(np.float32))
        images, (uv,) = random_shift(images, cfg.train.augment.shift_px, gen, (uv,))
        loss = (model.locate_only(images, [it["instruction"] for it in items]) - uv).norm(dim=-1).mean()
        if batches is not None:
            loss = loss + scene_loss(model, batches, torch.device("cpu"))[0]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return model.eval()


def measure(model, frames: list[dict]) -> dict:
    with torch.no_grad():
        pred = np.concatenate([model.locate_only(torch.from_numpy(np.stack([f["image"] for f in frames[i:i + 32]])),
                                                 [f["instruction"] for f in frames[i:i + 32]]).numpy()
                               for i in range(0, len(frames), 32)])
    uv = np.stack([f["uv"] for f in frames])
    err = np.linalg.norm(pred - uv, axis=1) * 256
    side = np.sign(pred[:, 0] - 0.5) == np.sign(uv[:, 0] - 0.5)  # the body stands at the image's centre column
    conf = np.array([f["confuser"] for f in frames])

    def cells(mask):
        return {"n": int(mask.sum()), "median_px": float(np.median(err[mask])),
                "within_10px": int((err[mask] <= 10).sum()), "right_side": int(side[mask].sum())}

    out = {"all": cells(np.ones(len(frames), bool)), "confuser": cells(conf)}
    for task in sorted({f["task"] for f in frames}):
        out[task] = cells(np.array([f["task"] == task for f in frames]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="configs/policy/swim_vla.yaml")
    ap.add_argument("--data", default="data/demos_canonical")
    ap.add_argument("--scenes", default="data/grounding_scenes")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=8, help="demonstration frames (and as many scenes) per step")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/locator_scenes")
    args = ap.parse_args()

    from swim_demos.dataset import DemoDataset
    from swim_demos.mirror import MirroredDemos
    from swim_vla.configuration_swim_vla import SwimVLAConfig

    base = SwimVLAConfig.from_yaml(args.config)
    demos = DemoDataset(args.data, tasks=["reaching", "grasping"])
    demos = MirroredDemos(demos) if base.train.augment.mirror else demos
    frames = test_frames(("reaching", "grasping"))
    results = {}
    for name, scenes in (("demonstrations", None), ("demonstrations + scenes", args.scenes)):
        d = base.to_dict()
        d["train"]["grounding_scenes"] = {"path": scenes, "batch_size": args.batch}
        cfg = SwimVLAConfig.from_dict(d)
        t0 = time.perf_counter()
        model = train_locator(cfg, demos, scenes, args.steps, args.batch, args.seed)
        results[name] = {"train_s": time.perf_counter() - t0, **measure(model, frames)}
        r = results[name]
        print(f"{name}: {args.steps} steps in {r['train_s'] / 60:.1f} min")
        for key in ("all", "reaching", "grasping", "confuser"):
            c = r[key]
            print(f"  {key:9s} n={c['n']:3d}  median {c['median_px']:5.1f} px  within 10 px {c['within_10px']:3d}"
                  f"  right side {c['right_side']:3d}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps({"args": vars(args), "results": results}, indent=1))
    print(f"written {out / 'results.json'}")


if __name__ == "__main__":
    main()
