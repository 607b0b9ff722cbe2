"""SWIM-VLA benchmark: predict latency (single query, 10 DDIM steps), training throughput
(fp32 vs bf16 autocast), parameter counts. Run by hand:

    .venv/bin/python benchmarks/policy.py [--config configs/policy/swim_vla.yaml] [--threads 2]

Target: p50 <= 25 ms per query on the 2-core CPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="configs/policy/swim_vla.yaml")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--train-steps", type=int, default=15)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from swim_vla.configuration_swim_vla import SwimVLAConfig
    from swim_vla.modeling_swim_vla import SwimVLAModel
    from swim_vla.normalization import normalizers_from_stats, proprio_input
    from swim_vla.policy import Policy
    from swim_vla.synthetic import SyntheticDemoDataset
    from swim_vla.train import _batch_to, collate, make_optimizer

    cfg = SwimVLAConfig.from_yaml(args.config)
    if cfg.tendon_velocity:  # its change normaliser comes from a real dataset's tendon series
        raise SystemExit(f"{args.config}: tendon_velocity configs are not measured here (the synthetic "
                         "dataset has no tendon series to normalise the change by)")
    ds = SyntheticDemoDataset(max(16, args.batch), seed=0)
    norms = normalizers_from_stats(ds.stats, dataclasses.asdict(cfg.normalization))
    torch.manual_seed(0)
    model = SwimVLAModel(cfg)
    counts = model.param_counts()
    print(f"config {args.config}  method {cfg.method}  device {args.device}  threads {args.threads}")
    print("parameters: " + ", ".join(f"{k} {v / 1e6:.2f}M" for k, v in counts.items()))

    pol = Policy(model, norms, {}, device=args.device)
    it = ds[0]
    for _ in range(10):
        pol.predict(it["image"], it["instruction"], it["tendons"], seed=0, step=0, previous_command=np.zeros(2, np.float32))
    ts = []
    for i in range(args.queries):
        t0 = time.perf_counter()
        pol.predict(it["image"], it["instruction"], it["tendons"], seed=i, step=0, previous_command=np.zeros(2, np.float32))
        ts.append(time.perf_counter() - t0)
    ts_ms = np.array(ts) * 1e3
    print(f"predict (1 query, {cfg.diffusion.num_inference_steps} DDIM steps): p50 {np.percentile(ts_ms, 50):.2f} ms  "
          f"p99 {np.percentile(ts_ms, 99):.2f} ms  mean {ts_ms.mean():.2f} ms  (target p50 <= 25 ms)")
    with torch.no_grad():
        img = torch.from_numpy(it["image"][None])
        ten = proprio_input(norms, it["tendons"][None], None, False, [0] if cfg.episode_clock else None,
                            np.zeros((1, 2), np.float32) if cfg.previous_command else None)
        enc = []
        for _ in range(50):
            t0 = time.perf_counter()
            model.encode(img, [it["instruction"]], ten)
            enc.append(time.perf_counter() - t0)
    print(f"  of which encoder f_theta once: p50 {np.median(enc) * 1e3:.2f} ms")

    model.train()
    dev = torch.device(args.device)
    items = [dict(ds[i], step=0, prev_command=np.zeros(2, np.float32)) for i in range(args.batch)]
    b = _batch_to(collate(items), dev, norms, clock=cfg.episode_clock, last_command=cfg.previous_command)
    opt = make_optimizer([p for p in model.parameters() if p.requires_grad], cfg)  # what training uses
    for bf16 in (False, True):
        times = []
        for s in range(args.train_steps + 3):
            t0 = time.perf_counter()
            with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=bf16):
                out = model(b["images"], b["instructions"], b["tendons"], b["actions"], b["action_mask"], b["anchors"])
            opt.zero_grad()
            out["loss"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            if s >= 3:
                times.append(time.perf_counter() - t0)
        step = float(np.median(times))
        print(f"train step batch {args.batch} {'bf16 autocast' if bf16 else 'fp32'}: {step * 1e3:.1f} ms/step, "
              f"{args.batch / step:.1f} samples/s")


if __name__ == "__main__":
    main()
