"""`swim-flow eval`: success rates of a checkpoint on held-out conditions (virtual rollout)."""

from __future__ import annotations

import argparse
import math


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "eval", help="success rates of a policy checkpoint on held-out conditions (virtual rollout)",
        description="Roll a policy checkpoint out in simulation, one rollout per condition, K of H "
                    "commands executed per query, and write results.jsonl, summary.md (per task, per "
                    "instruction template, per target shape with grasping's failures by the wrap they "
                    "reached) and outcomes.png.")
    p.add_argument("--policy", required=True, help="checkpoint directory (from `swim-flow train`)")
    p.add_argument("--out", required=True, help="output directory for the results")
    p.add_argument("--task", action="append", choices=["packing", "reaching", "grasping"],
                   help="task to evaluate (repeatable; default: all three)")
    p.add_argument("--split", default="test", choices=["train", "test"])
    p.add_argument("--conditions", type=_positive, default=None, help="first N conditions per task (default: all)")
    p.add_argument("--execute", type=_positive, default=8, help="commands executed per query, K (default 8)")
    p.add_argument("--max-steps", type=_positive, default=100, help="longest sequence, in 0.1 s steps (default 100)")
    p.add_argument("--phrasing", default="train", choices=["train", "heldout"],
                   help="instruction templates: those used in training, or held-out wordings")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tries", type=_positive, default=1,
                   help="virtual rollouts per condition until one succeeds (SWIM re-planning; default 1 = the "
                        "paper's single rollout). In simulation this is pass@N: the planning world is the judge")
    p.add_argument("--no-stop", action="store_true",
                   help="run every rollout to --max-steps instead of stopping at virtual success, and judge "
                        "where it ends: does the policy keep what it reached (a deployment that goes on "
                        "querying, like direct, ends there)")
    p.add_argument("--ensemble", type=_decay, default=None, metavar="M",
                   help="temporal ensembling (ACT): each command is the mean of every chunk's prediction of its "
                        "step, weighted exp(-M i) from the oldest (default: off, the newest chunk only, the paper's)")
    p.add_argument("--judge-every", type=_positive, default=None, metavar="N",
                   help="judge completion every N steps instead of at each query's end (e.g. 8 with --execute 1, "
                        "to stop where the paper's K = 8 would)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_run)


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _decay(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
    return value


def _run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from swim_flow.errors import UserError

    if not Path(args.policy).is_dir():
        raise UserError(f"--policy {args.policy}: no such checkpoint directory")
    from swim_vla.checkpoint import read_checkpoint

    read_checkpoint(args.policy)  # a directory that is not a checkpoint: CheckpointError, a UserError
    from .evaluate import evaluate_policy

    scores = evaluate_policy(args.policy, args.out, args.task, args.split, args.conditions,
                             args.execute, args.max_steps, args.seed, progress=not args.no_progress,
                             phrasing=args.phrasing, tries=args.tries, stop_on_success=not args.no_stop,
                             ensemble=args.ensemble, judge_every=args.judge_every)
    for s in scores.values():
        print(f"{s.task:9s} {s.successes:3d}/{s.trials:<3d} = {100 * s.rate:5.1f}%")
    print(f"results in {args.out}/summary.md, {args.out}/outcomes.png")
    return 0
