"""``swim-flow benchmark sim``: the paper's four-method simulation table on this machine."""

from __future__ import annotations

import argparse

from pathlib import Path

from .benchmark_sim import METHODS, TASKS
from .cli import _positive


def register(subparsers) -> None:
    p = subparsers.add_parser("benchmark", help="reproducible benchmarks (sim: the four-method simulation table)")
    sub = p.add_subparsers(dest="benchmark", required=True, metavar="{sim,grounding}")
    s = sub.add_parser(
        "sim", help="train (or take) the four methods and evaluate them on all held-out test conditions",
        description="Trains configs/policy/<method>.yaml for each method on the same data with the same steps and "
                    "seed (resuming where a previous run stopped), evaluates each by SWIM virtual rollout on all "
                    "held-out test conditions with the training and the held-out phrasings, and writes table.md "
                    "(Wilson 95 %% intervals, the paper's Table III beside), table.json and success.png.")
    s.add_argument("--data", default="data/demos_canonical",
                   help="demonstration dataset (default data/demos_canonical: the shipped checkpoint's, made by "
                        "`swim-flow demos generate --out data/demos_canonical --expert grasping=canonical`)")
    s.add_argument("--out", default="runs/benchmark_sim", help="output directory (default runs/benchmark_sim)")
    s.add_argument("--steps", type=_positive, default=20000, help="training steps per method (default 20000)")
    s.add_argument("--method", action="append", choices=METHODS, help="method to include (repeatable; default all four)")
    s.add_argument("--configs", default="configs/policy", help="directory of <method>.yaml configs")
    s.add_argument("--take", action="append", default=[], metavar="METHOD=CHECKPOINT",
                   help="evaluate this checkpoint for METHOD instead of training it (repeatable)")
    s.add_argument("--task", action="append", choices=TASKS, help="task (repeatable; default all three)")
    s.add_argument("--conditions", type=_positive, default=None, help="first N test conditions per task (default all)")
    s.add_argument("--phrasing", action="append", choices=["train", "heldout"],
                   help="instruction wording to evaluate (repeatable; default both)")
    s.add_argument("--no-progress", action="store_true")
    s.set_defaults(func=_run)
    g = sub.add_parser(
        "grounding", help="does a checkpoint bend towards the named target? (first chunk, all test conditions)",
        description="Queries the policy once on each held-out condition's reset observation and compares the "
                    "first chunk's bending side with the side the instruction asks for, per task, shape, colour, "
                    "bearing and layout; renames the target to an object on the other side to test whether the "
                    "instruction steers the side. Writes grounding.md and grounding.jsonl.")
    g.add_argument("--policy", required=True, help="checkpoint directory")
    g.add_argument("--out", required=True, help="output directory")
    g.add_argument("--eval", default=None, help="an evaluation's results.jsonl, to join each rollout's outcome")
    g.add_argument("--task", action="append", choices=TASKS, help="task (repeatable; default all three)")
    g.add_argument("--conditions", type=_positive, default=None, help="first N test conditions per task (default all)")
    g.add_argument("--no-progress", action="store_true")
    g.set_defaults(func=_run_grounding)


def _run(args: argparse.Namespace) -> int:
    from swim_flow.errors import UserError

    from .benchmark_sim import BenchmarkConfig, run_benchmark

    take = {}
    for item in args.take:
        method, sep, path = item.partition("=")
        if not sep or not path:
            raise UserError(f"--take {item!r}: expected METHOD=CHECKPOINT_DIR")
        if method not in METHODS:
            raise UserError(f"--take {item!r}: unknown method {method!r} (one of {', '.join(METHODS)})")
        take[method] = path
    methods = tuple(args.method) if args.method else METHODS
    cfg = BenchmarkConfig(data=args.data, out=args.out, steps=args.steps, methods=methods, configs_dir=args.configs,
                          take=take, phrasings=tuple(args.phrasing or ("train", "heldout")),
                          tasks=tuple(args.task or TASKS), conditions=args.conditions, progress=not args.no_progress)
    run_benchmark(cfg)
    print((Path(args.out) / "table.md").read_text(), end="")
    print(f"table, plot and per-method evaluations in {args.out}/")
    return 0


def _run_grounding(args: argparse.Namespace) -> int:
    from swim_flow.errors import UserError
    from swim_vla.checkpoint import read_checkpoint

    from .grounding import diagnose, write

    if not Path(args.policy).is_dir():
        raise UserError(f"--policy {args.policy}: no such checkpoint directory")
    read_checkpoint(args.policy)
    if args.eval and not Path(args.eval).is_file():
        raise UserError(f"--eval {args.eval}: no such results.jsonl")
    rows = diagnose(args.policy, tuple(args.task or TASKS), args.conditions, args.eval, progress=not args.no_progress)
    md = write(rows, args.out, f"`{args.policy}` on the held-out test conditions")
    print(md.read_text(), end="")
    return 0
