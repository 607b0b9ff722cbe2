"""``swim-flow train``: plugs into the swim_flow CLI via the ``swim_flow.commands`` entry point."""

from __future__ import annotations

import argparse


def register(subparsers: "argparse._SubParsersAction") -> None:
    p = subparsers.add_parser("train", help="train a SWIM-VLA policy (or an ablation/baseline config)")
    p.add_argument("--config", required=True, help="policy YAML, e.g. configs/policy/swim_vla.yaml")
    p.add_argument("--data", required=True, help="demonstration dataset directory (swim_demos format)")
    p.add_argument("--out", required=True, help="output directory (checkpoints, metrics.csv, loss_curves.png, policy/)")
    p.add_argument("--steps", type=int, default=None, help="override train.steps")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    p.add_argument("--device", default=None, help="cpu | cuda[:i] (default: cuda if available)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from .configuration_swim_vla import SwimVLAConfig
    from .train import train

    cfg = SwimVLAConfig.from_yaml(args.config)
    if args.steps is not None and args.steps <= 0:
        raise SystemExit("--steps must be a positive integer")
    res = train(cfg, args.out, data_dir=args.data, steps=args.steps, resume=args.resume, device=args.device)
    if "policy" in res:
        m = res["metrics"]
        print(f"done: {res['steps']} steps, loss {m.get('loss', float('nan')):.4f}; policy at {res['policy']}; "
              f"curves at {res['plot']}")
    return 0
