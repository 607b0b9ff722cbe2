"""``swim-flow demos ...``: generate, correct, scenes, stats, report. Heavy imports live inside the handlers."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from swim_flow.errors import UserError

TASKS = ("packing", "reaching", "grasping")


def register(subparsers: Any) -> None:
    """Add the ``demos`` command group to the swim-flow CLI."""
    p = subparsers.add_parser("demos", help="expert demonstrations and the training dataset")
    sub = p.add_subparsers(dest="demos_command", metavar="{generate,correct,scenes,stats,report}")
    sub.required = True

    g = sub.add_parser("generate", help="generate (or resume) a demonstration dataset")
    g.add_argument("--out", required=True, help="dataset directory (resumes if it exists)")
    g.add_argument("--task", action="append", choices=TASKS,
                   help="task to generate (repeatable; default: all three)")
    g.add_argument("--conditions", type=int, default=None,
                   help="cap on training conditions per task (default: the paper's 18/32/148)")
    g.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    g.add_argument("--seed", type=int, default=0, help="base seed of the experts' search")
    g.add_argument("--per-condition", type=int, default=4, help="trajectories per condition")
    g.add_argument("--max-draws", type=int, default=24,
                   help="conditions tried per training slot before it is recorded as failed: a slot "
                        "whose condition the expert cannot solve is redrawn (same split, same "
                        "shape/direction); 1 = never redraw; a resume with a larger value "
                        "retries the failed slots (default 24)")
    g.add_argument("--confusers", action="append", type=_confuser_choice, default=[], metavar="[TASK=]P",
                   help="share of reaching/grasping training layouts whose first distractor has the "
                        "target's colour and another shape: P for both tasks, TASK=P for one "
                        "(repeatable, the last for a task wins; default 0: the paper's sampler)")
    g.add_argument("--expert", action="append", type=_expert_choice, default=[], metavar="TASK=NAME",
                   help="another expert for a task (repeatable): grasping=canonical gives consistent "
                        "grasps (no swing, near one profile, the four most alike: the shipped "
                        "checkpoint's data), grasping=feedback the closed-loop wrap controller "
                        "(swim_demos/experts/wrap_feedback.py), grasping=robust the canonical grasps that "
                        "survive most perturbed replays, grasping=pose_robust those that also survive the target "
                        "turned and moved a little, grasping=refined the canonical grasps and, where "
                        "they find none, grasps refined from their best in command space, grasping=ratchet "
                        "grasps that ease and re-pull the drive in cycles; default: each "
                        "task's own expert")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g.set_defaults(func=_generate)

    c = sub.add_parser("correct", help="corrective demonstrations from a policy's own failures (DAgger "
                                        "with the experts): a new dataset = the source + them")
    c.add_argument("--source", required=True, help="complete dataset the policy was trained on")
    c.add_argument("--policy", required=True, help="checkpoint directory to roll out")
    c.add_argument("--out", required=True, help="new dataset directory (resumes if it exists)")
    c.add_argument("--task", action="append", choices=TASKS,
                   help="task to correct (repeatable; default: reaching and grasping)")
    c.add_argument("--branch-steps", type=_int_list, default=(8, 16, 24, 32, 48), metavar="T,T,...",
                   help="steps of a failed rollout the expert plans on from (default 8,16,24,32,48)")
    c.add_argument("--policy-seeds", type=_int_list, default=(0, 1), metavar="S,S,...",
                   help="one policy rollout per seed and condition (default 0,1)")
    c.add_argument("--keep-successes", action="store_true",
                   help="record the policy's successful rollouts as episodes too (self-imitation)")
    c.add_argument("--no-branch", action="store_true",
                   help="plan no expert continuations (with --keep-successes: only the policy's successes)")
    c.add_argument("--conditions", type=int, default=None, help="cap on conditions per task (default: all)")
    c.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    c.add_argument("--seed", type=int, default=0, help="base seed of the experts' search")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")
    c.set_defaults(func=_correct)

    sc = sub.add_parser("scenes", help="grounding scenes: first frames of fresh training layouts with their "
                                       "targets' positions, for the target locator (train.grounding_scenes)")
    sc.add_argument("--out", required=True, help="scenes directory (an unfinished one is redone)")
    sc.add_argument("--n", type=int, default=4000, help="number of scenes (default 4000)")
    sc.add_argument("--task", action="append", choices=("reaching", "grasping"),
                    help="task whose layouts to draw, in turn (repeatable; default: reaching and grasping)")
    sc.add_argument("--seed", type=int, default=0, help="layout seed (sampler seed 1000 + this)")
    sc.add_argument("--confusers", type=float, default=0.5, metavar="P",
                    help="share of layouts whose first distractor has the target's colour and another shape "
                         "(default 0.5)")
    sc.add_argument("--no-progress", action="store_true", help="no progress bar")
    sc.set_defaults(func=_scenes)

    s = sub.add_parser("stats", help="recompute, save and print dataset statistics")
    s.add_argument("dir")
    s.set_defaults(func=_stats)

    r = sub.add_parser("report", help="contact sheet + summary table + expert test success rate")
    r.add_argument("dir")
    r.add_argument("--out", default=None, help="output folder (default DIR/report)")
    r.add_argument("--test-conditions", type=int, default=None,
                   help="test conditions per task to measure the expert on (default: all "
                        "50/50/100; 0 = skip)")
    r.add_argument("--workers", type=int, default=2, help="processes for the test rollouts")
    r.add_argument("--seed", type=int, default=0)
    r.set_defaults(func=_report)


def _generate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from swim_demos.generate import GenerateConfig, format_summary, generate

    cfg = GenerateConfig(out=args.out, tasks=tuple(args.task or TASKS), conditions=args.conditions,
                         workers=args.workers, seed=args.seed, n_per_condition=args.per_condition,
                         max_draws=args.max_draws, confusers=_confuser_shares(args.confusers),
                         experts=dict(args.expert), progress=not args.no_progress)
    try:
        run = generate(cfg)
    except (ValueError, LookupError, RuntimeError) as exc:
        raise UserError(str(exc)) from exc
    print(format_summary(run, Path(args.out)))
    return 0


def _scenes(args: argparse.Namespace) -> int:
    from swim_demos.grounding_scenes import TASKS as SCENE_TASKS, SceneGenConfig, generate_scenes

    cfg = SceneGenConfig(out=args.out, n=args.n, tasks=tuple(args.task or SCENE_TASKS), seed=args.seed,
                         confusers=args.confusers)
    try:
        man = generate_scenes(cfg, progress=not args.no_progress)
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    per = ", ".join(f"{t} {k}" for t, k in man["per_task"].items())
    print(f"{args.out}: {man['count']} grounding scenes ({per}), fingerprint {man['fingerprint']}")
    return 0


def _confuser_choice(text: str) -> tuple[str | None, float]:
    """``P`` or ``TASK=P`` for ``--confusers`` (None = both tasks; shares are checked with the rest)."""
    task, sep, share = text.rpartition("=")
    try:
        value = float(share)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected P or TASK=P with P a number (e.g. reaching=1), got {text!r}")
    if sep and not task.strip():
        raise argparse.ArgumentTypeError(f"expected TASK=P (e.g. reaching=1), got {text!r}")
    return (task.strip() if sep else None), value


def _confuser_shares(choices: list[tuple[str | None, float]]) -> float | dict[str, float]:
    """The ``--confusers`` given, in order: a number when every one names both tasks, else per task."""
    from swim_demos.generate import CONFUSER_TASKS

    if all(task is None for task, _ in choices):
        return choices[-1][1] if choices else 0.0
    shares: dict[str, float] = {}
    for task, share in choices:
        shares.update({t: share for t in CONFUSER_TASKS} if task is None else {task: share})
    return shares


def _expert_choice(text: str) -> tuple[str, str]:
    """``TASK=NAME`` for ``--expert`` (the names are checked with the rest of the settings)."""
    task, sep, name = text.partition("=")
    if not sep or not task or not name:
        raise argparse.ArgumentTypeError(f"expected TASK=NAME (e.g. grasping=feedback), got {text!r}")
    return task.strip(), name.strip()


def _int_list(text: str) -> tuple[int, ...]:
    """``8,16,24`` -> (8, 16, 24); argparse names the option when this raises."""
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError("expected at least one integer")
    return values


def _correct(args: argparse.Namespace) -> int:
    from swim_demos import format as fmt
    from swim_demos.corrections import CorrectConfig, correct, format_summary

    cfg = CorrectConfig(source=args.source, policy=args.policy, out=args.out,
                        tasks=tuple(args.task or ("reaching", "grasping")),
                        branch_steps=() if args.no_branch else args.branch_steps,
                        policy_seeds=args.policy_seeds, keep_successes=args.keep_successes,
                        seed=args.seed, conditions=args.conditions,
                        workers=args.workers, progress=not args.no_progress)
    try:
        run = correct(cfg)
    except (fmt.DatasetFormatError, ValueError, RuntimeError) as exc:
        raise UserError(str(exc)) from exc
    print(format_summary(run))
    print(f"wrote {args.out} (train on it with `swim-flow train --data {args.out}`)")
    return 0


def _stats(args: argparse.Namespace) -> int:
    from swim_demos import format as fmt
    from swim_demos.stats import format_stats, stats_from_disk, write_stats

    try:
        fmt.check_manifest(__import__("pathlib").Path(args.dir))
        stats = stats_from_disk(args.dir)
    except (fmt.DatasetFormatError, ValueError) as exc:
        raise UserError(str(exc)) from exc
    path = write_stats(args.dir, stats)
    print(format_stats(stats))
    print(f"wrote {path}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from swim_demos import format as fmt
    from swim_demos.report import make_report

    try:
        make_report(args.dir, out=args.out, test_conditions=args.test_conditions, seed=args.seed,
                    workers=args.workers)
    except (fmt.DatasetFormatError, ValueError) as exc:
        raise UserError(str(exc)) from exc
    return 0


def main(argv: list[str] | None = None) -> int:
    """Standalone entry (``python -m swim_demos.cli demos ...``) without the other plugins; errors
    are reported as by ``swim-flow``."""
    from swim_flow.cli import run_command

    parser = argparse.ArgumentParser(prog="swim-flow")
    register(parser.add_subparsers(dest="command", required=True))
    return run_command(parser, parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
