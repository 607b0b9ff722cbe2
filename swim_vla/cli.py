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
    """Errors the user can fix are raised as UserErrors; ``swim-flow`` prints them in one line."""
    from pathlib import Path

    from swim_flow.errors import UserError

    from .configuration_swim_vla import SwimVLAConfig

    cfg = SwimVLAConfig.from_yaml(args.config)  # ConfigError is a UserError
    if args.steps is not None and args.steps <= 0:
        raise UserError(f"--steps {args.steps}: must be a positive integer")
    if not Path(args.data).is_dir():
        raise UserError(f"--data {args.data}: no such dataset directory")
    from swim_demos.format import DatasetFormatError

    from .train import train

    try:
        res = train(cfg, args.out, data_dir=args.data, steps=args.steps, resume=args.resume, device=args.device)
    except DatasetFormatError as exc:
        raise UserError(f"--data: {exc}") from exc
    if "policy" in res:
        m = res["metrics"]
        print(f"done: {res['steps']} steps, loss {m.get('loss', float('nan')):.4f}; policy at {res['policy']}; "
              f"curves at {res['plot']}")
    return 0
